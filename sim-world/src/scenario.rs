//! Scenario generator (placeholder).
