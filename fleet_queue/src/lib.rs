//! The fleet queue: one operator, many robots.
//!
//! Not implemented yet (issue 5): the queue, the single-operator lock, input routing, metrics,
//! the fleet-size rule and the `fleet_queue` node will live here.
