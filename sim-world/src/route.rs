//! Routing: CityFlow's Dijkstra expansion of anchor roads, and the router that turns a route into the drivable path (lanes and lane links) a vehicle follows.

use crate::cxx::PriorityQueue;
use crate::roadnet::RoadNet;
use crate::vehicle::NONE;

/// `Router::dijkstra` from `start` to `end`, appending the path (without `start`) to `out`.
///
/// Edge weight: the next road's average lane length; ties resolved as libstdc++'s
/// `priority_queue` resolves them.
pub fn dijkstra(net: &RoadNet, start: u32, end: u32, out: &mut Vec<u32>) -> bool {
    let n = net.roads.len();
    let mut dis = vec![f64::NAN; n];
    let mut from = vec![NONE; n];
    let mut visited = vec![false; n];
    let mut queue = PriorityQueue::new(|a: &(u32, f64), b: &(u32, f64)| a.1 > b.1);
    let mut success = false;
    dis[start as usize] = 0.0;
    queue.push((start, 0.0));
    while let Some((cur, _)) = queue.top() {
        if cur == end {
            success = true;
            break;
        }
        queue.pop();
        if visited[cur as usize] {
            continue;
        }
        visited[cur as usize] = true;
        let cur_dis = dis[cur as usize];
        let here = &net.intersections[net.roads[cur as usize].end as usize];
        for &adj in &here.roads {
            if !net.road_connects(cur, adj) {
                continue;
            }
            let new_dis = cur_dis + net.roads[adj as usize].average_length;
            let old = dis[adj as usize];
            if old.is_nan() || new_dis < old {
                from[adj as usize] = cur;
                dis[adj as usize] = new_dis;
                queue.push((adj, new_dis));
            }
        }
    }
    let mut path = vec![end];
    let mut it = from[end as usize];
    while it != NONE && it != start {
        path.push(it);
        it = from[it as usize];
    }
    out.extend(path.iter().rev());
    success
}

/// `Router::updateShortestPath`: the full road sequence through the anchors, or `None` when a
/// leg cannot be found or the result has a single road.
pub fn expand(net: &RoadNet, anchors: &[u32]) -> Option<Vec<u32>> {
    let mut route = vec![anchors[0]];
    for w in anchors.windows(2) {
        if w[0] == w[1] {
            continue;
        }
        if !dijkstra(net, w[0], w[1], &mut route) {
            return None;
        }
    }
    (route.len() > 1).then_some(route)
}

/// Lanes of the route's first road that have a link to its second road (the insertion
/// candidates, one of which is drawn at random).
pub fn first_lane_candidates<'a>(
    net: &'a RoadNet,
    route: &'a [u32],
) -> impl Iterator<Item = u32> + 'a {
    net.roads[route[0] as usize]
        .lanes()
        .filter(move |&l| net.lane_reaches(l, route[1]))
}

/// The router's choice of lane link out of `lane` on road `route[k]`, or `None` on the last
/// road or when no link fits (`Router::getNextDrivable`).
pub fn next_link(net: &RoadNet, route: &[u32], k: usize, lane: u32) -> Option<u32> {
    if k + 1 >= route.len() {
        return None;
    }
    let cur_index = net.lanes[lane as usize].index as i64;
    let mut best = None;
    let mut best_diff = i64::MAX;
    for link in net.links_to_road(lane, route[k + 1]) {
        let end_lane = net.links[link as usize].end_lane;
        if k + 2 < route.len() && !net.lane_reaches(end_lane, route[k + 2]) {
            continue;
        }
        let diff = (net.lanes[end_lane as usize].index as i64 - cur_index).abs();
        if diff < best_diff {
            best_diff = diff;
            best = Some(link);
        }
    }
    best
}

/// The whole drivable path from `first_lane`: lane, link, lane, … as drivable indices (lanes
/// as lane indices, links as `n_lanes + link`). Returns whether it reaches the last road.
pub fn drivable_path(net: &RoadNet, route: &[u32], first_lane: u32, out: &mut Vec<u32>) -> bool {
    let n_lanes = net.lanes.len() as u32;
    let mut lane = first_lane;
    out.push(lane);
    for k in 0..route.len() {
        if k + 1 == route.len() {
            return true;
        }
        match next_link(net, route, k, lane) {
            Some(link) => {
                out.push(n_lanes + link);
                lane = net.links[link as usize].end_lane;
                out.push(lane);
            }
            None => return false,
        }
    }
    true
}
