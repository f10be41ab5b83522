//! Ports of the libstdc++ algorithms whose tie behaviour CityFlow's results depend on.
//!
//! CityFlow sorts each lane link's cross list with the unstable `std::sort` and expands routes
//! with a `std::priority_queue`. Equal keys come out in an order that only these exact
//! algorithms reproduce, and the order matters (the first blocking cross names the blocker, the
//! first route found wins a distance tie), so they are ported here step by step.

/// libstdc++'s `_S_threshold`.
const THRESHOLD: usize = 16;

/// `std::sort(v.begin(), v.end(), less)` exactly as libstdc++ (introsort + final insertion sort).
pub fn sort<T: Copy>(v: &mut [T], less: &impl Fn(&T, &T) -> bool) {
    let n = v.len();
    if n < 2 {
        return;
    }
    let depth = 2 * (usize::BITS - 1 - n.leading_zeros()) as usize;
    introsort_loop(v, 0, n, depth, less);
    final_insertion_sort(v, 0, n, less);
}

fn introsort_loop<T: Copy>(
    v: &mut [T],
    first: usize,
    mut last: usize,
    mut depth: usize,
    less: &impl Fn(&T, &T) -> bool,
) {
    while last - first > THRESHOLD {
        if depth == 0 {
            partial_sort(v, first, last, last, less);
            return;
        }
        depth -= 1;
        let cut = unguarded_partition_pivot(v, first, last, less);
        introsort_loop(v, cut, last, depth, less);
        last = cut;
    }
}

fn unguarded_partition_pivot<T: Copy>(
    v: &mut [T],
    first: usize,
    last: usize,
    less: &impl Fn(&T, &T) -> bool,
) -> usize {
    let mid = first + (last - first) / 2;
    move_median_to_first(v, first, first + 1, mid, last - 1, less);
    unguarded_partition(v, first + 1, last, first, less)
}

fn move_median_to_first<T: Copy>(
    v: &mut [T],
    result: usize,
    a: usize,
    b: usize,
    c: usize,
    less: &impl Fn(&T, &T) -> bool,
) {
    let pick = if less(&v[a], &v[b]) {
        if less(&v[b], &v[c]) {
            b
        } else if less(&v[a], &v[c]) {
            c
        } else {
            a
        }
    } else if less(&v[a], &v[c]) {
        a
    } else if less(&v[b], &v[c]) {
        c
    } else {
        b
    };
    v.swap(result, pick);
}

fn unguarded_partition<T: Copy>(
    v: &mut [T],
    mut first: usize,
    mut last: usize,
    pivot: usize,
    less: &impl Fn(&T, &T) -> bool,
) -> usize {
    loop {
        while less(&v[first], &v[pivot]) {
            first += 1;
        }
        last -= 1;
        while less(&v[pivot], &v[last]) {
            last -= 1;
        }
        if first >= last {
            return first;
        }
        v.swap(first, last);
        first += 1;
    }
}

fn final_insertion_sort<T: Copy>(
    v: &mut [T],
    first: usize,
    last: usize,
    less: &impl Fn(&T, &T) -> bool,
) {
    if last - first > THRESHOLD {
        insertion_sort(v, first, first + THRESHOLD, less);
        for i in first + THRESHOLD..last {
            unguarded_linear_insert(v, i, less);
        }
    } else {
        insertion_sort(v, first, last, less);
    }
}

fn insertion_sort<T: Copy>(v: &mut [T], first: usize, last: usize, less: &impl Fn(&T, &T) -> bool) {
    if first == last {
        return;
    }
    for i in first + 1..last {
        if less(&v[i], &v[first]) {
            let val = v[i];
            v.copy_within(first..i, first + 1);
            v[first] = val;
        } else {
            unguarded_linear_insert(v, i, less);
        }
    }
}

fn unguarded_linear_insert<T: Copy>(v: &mut [T], mut last: usize, less: &impl Fn(&T, &T) -> bool) {
    let val = v[last];
    let mut next = last - 1;
    while less(&val, &v[next]) {
        v[last] = v[next];
        last = next;
        if next == 0 {
            break;
        }
        next -= 1;
    }
    v[last] = val;
}

/// `__push_heap`: moves `value` up from `hole` towards `top`.
fn push_heap_hole<T: Copy>(
    v: &mut [T],
    first: usize,
    mut hole: usize,
    top: usize,
    value: T,
    less: &impl Fn(&T, &T) -> bool,
) {
    let mut parent = hole.wrapping_sub(1) / 2;
    while hole > top && less(&v[first + parent], &value) {
        v[first + hole] = v[first + parent];
        hole = parent;
        parent = hole.wrapping_sub(1) / 2;
    }
    v[first + hole] = value;
}

/// `__adjust_heap`.
fn adjust_heap<T: Copy>(
    v: &mut [T],
    first: usize,
    mut hole: usize,
    len: usize,
    value: T,
    less: &impl Fn(&T, &T) -> bool,
) {
    let top = hole;
    let mut second = hole;
    while len >= 1 && second < (len - 1) / 2 {
        second = 2 * (second + 1);
        if less(&v[first + second], &v[first + second - 1]) {
            second -= 1;
        }
        v[first + hole] = v[first + second];
        hole = second;
    }
    if len & 1 == 0 && len >= 2 && second == (len - 2) / 2 {
        second = 2 * (second + 1);
        v[first + hole] = v[first + second - 1];
        hole = second - 1;
    }
    push_heap_hole(v, first, hole, top, value, less);
}

/// `__pop_heap(first, last, result)`.
fn pop_heap_into<T: Copy>(
    v: &mut [T],
    first: usize,
    last: usize,
    result: usize,
    less: &impl Fn(&T, &T) -> bool,
) {
    let value = v[result];
    v[result] = v[first];
    adjust_heap(v, first, 0, last - first, value, less);
}

fn make_heap<T: Copy>(v: &mut [T], first: usize, last: usize, less: &impl Fn(&T, &T) -> bool) {
    let len = last - first;
    if len < 2 {
        return;
    }
    let mut parent = (len - 2) / 2;
    loop {
        let value = v[first + parent];
        adjust_heap(v, first, parent, len, value, less);
        if parent == 0 {
            return;
        }
        parent -= 1;
    }
}

fn partial_sort<T: Copy>(
    v: &mut [T],
    first: usize,
    middle: usize,
    last: usize,
    less: &impl Fn(&T, &T) -> bool,
) {
    make_heap(v, first, middle, less);
    for i in middle..last {
        if less(&v[i], &v[first]) {
            pop_heap_into(v, first, middle, i, less);
        }
    }
    let mut end = middle;
    while end - first > 1 {
        end -= 1;
        pop_heap_into(v, first, end, end, less);
    }
}

/// `std::priority_queue<T, std::vector<T>, Less>`: `top` is the element that is not `less`
/// than any other, with libstdc++'s exact tie order.
pub struct PriorityQueue<T: Copy, F: Fn(&T, &T) -> bool> {
    heap: Vec<T>,
    less: F,
}

impl<T: Copy, F: Fn(&T, &T) -> bool> PriorityQueue<T, F> {
    /// An empty queue ordered by `less`.
    pub fn new(less: F) -> Self {
        PriorityQueue {
            heap: Vec::new(),
            less,
        }
    }

    /// Removes every element, keeping the allocation.
    pub fn clear(&mut self) {
        self.heap.clear();
    }

    /// `push`.
    pub fn push(&mut self, value: T) {
        self.heap.push(value);
        let n = self.heap.len();
        push_heap_hole(&mut self.heap, 0, n - 1, 0, value, &self.less);
    }

    /// `top`, or `None` when empty.
    pub fn top(&self) -> Option<T> {
        self.heap.first().copied()
    }

    /// `pop`.
    pub fn pop(&mut self) {
        let n = self.heap.len();
        if n > 1 {
            pop_heap_into(&mut self.heap, 0, n - 1, n - 1, &self.less);
        }
        self.heap.pop();
    }

    /// Whether the queue is empty.
    pub fn is_empty(&self) -> bool {
        self.heap.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sort_sorts_and_ties_are_deterministic() {
        let mut seed = 12345u64;
        for n in [0usize, 1, 2, 5, 16, 17, 18, 40, 100, 1000] {
            let mut v: Vec<(u32, usize)> = (0..n)
                .map(|i| {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (((seed >> 33) % 7) as u32, i)
                })
                .collect();
            sort(&mut v, &|a: &(u32, usize), b: &(u32, usize)| a.0 < b.0);
            assert!(v.windows(2).all(|w| w[0].0 <= w[1].0), "n={n}");
            let mut ids: Vec<usize> = v.iter().map(|x| x.1).collect();
            ids.sort_unstable();
            assert_eq!(ids, (0..n).collect::<Vec<_>>());
        }
    }

    #[test]
    fn priority_queue_pops_minimum_first() {
        let mut q = PriorityQueue::new(|a: &(u32, f64), b: &(u32, f64)| a.1 > b.1);
        for (i, d) in [5.0, 1.0, 3.0, 1.0, 9.0, 0.5].iter().enumerate() {
            q.push((i as u32, *d));
        }
        let mut out = vec![];
        while let Some(t) = q.top() {
            out.push(t.1);
            q.pop();
        }
        assert_eq!(out, vec![0.5, 1.0, 1.0, 3.0, 5.0, 9.0]);
    }
}
