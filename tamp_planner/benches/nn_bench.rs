//! Nearest-neighbour structures at RRT tree sizes: the planner's brute-force SoA index against
//! kiddo's mutable k-d tree (f32 and f64), in 7-D joint space. Each round inserts one point and
//! queries one, as RRT-Connect does, from an empty structure up to the final size; the figure
//! is the mean time per insert+query over the last quarter of the growth (when the structure
//! holds 75–100 % of the final size). Prints a table; asserts nothing about speed, but checks
//! that all structures agree on the nearest point's distance.
//!
//! Run: `cargo bench -p tamp_planner --bench nn_bench`.

use std::hint::black_box;
use std::time::Instant;

use kiddo::{MutableKdTree, SquaredEuclidean};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};
use tamp_planner::motion::nn::NearestNeighbors;
use tamp_planner::motion::space::{distance, ArmConfig, ARM_DOF};

fn random(rng: &mut ChaCha8Rng) -> ArmConfig {
    let mut q = [0.0; ARM_DOF];
    for v in &mut q {
        *v = rng.random_range(-2.9..2.9);
    }
    q
}

/// Nanoseconds per insert+query in the last quarter; the sum of result distances (for the
/// cross-check).
fn run(
    n: usize,
    reps: usize,
    mut reset: impl FnMut(),
    mut step: impl FnMut(&ArmConfig, &ArmConfig, usize) -> f64,
) -> (f64, f64) {
    let mut best = f64::INFINITY;
    let mut check = 0.0;
    for _ in 0..reps {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let pts: Vec<(ArmConfig, ArmConfig)> = (0..n)
            .map(|_| (random(&mut rng), random(&mut rng)))
            .collect();
        reset();
        let warm = n * 3 / 4;
        for (i, (p, q)) in pts[..warm].iter().enumerate() {
            black_box(step(p, q, i));
        }
        check = 0.0;
        let t = Instant::now();
        for (i, (p, q)) in pts[warm..].iter().enumerate() {
            check += step(p, q, warm + i);
        }
        let ns = t.elapsed().as_nanos() as f64 / (n - warm) as f64;
        best = best.min(ns);
    }
    (best, check)
}

fn main() {
    println!(
        "nearest neighbour, 7-D, one insert + one query per round (ns per round, best of reps)"
    );
    println!(
        "{:>7} {:>14} {:>14} {:>14}",
        "size", "brute f32 SoA", "kiddo f32", "kiddo f64"
    );
    for &n in &[16usize, 64, 256, 1024, 4096, 16384] {
        let reps = (200_000 / n).clamp(3, 200);
        let pts_store = std::cell::RefCell::new(Vec::<ArmConfig>::new());

        // Both closures need the structures mutably; they live in RefCells.
        let nn = std::cell::RefCell::new(NearestNeighbors::default());
        let (brute, c0) = run(
            n,
            reps,
            || {
                nn.borrow_mut().clear();
                pts_store.borrow_mut().clear();
            },
            |p, q, _| {
                let mut nn = nn.borrow_mut();
                let mut pts = pts_store.borrow_mut();
                nn.push(p);
                pts.push(*p);
                let i = nn.nearest(q).unwrap();
                distance(&pts[i], q)
            },
        );

        let t32 = std::cell::RefCell::new(MutableKdTree::<f32, ARM_DOF>::default());
        let (k32, c1) = run(
            n,
            reps,
            || {
                *t32.borrow_mut() = MutableKdTree::<f32, ARM_DOF>::default();
                pts_store.borrow_mut().clear();
            },
            |p, q, i| {
                let mut t = t32.borrow_mut();
                let mut pts = pts_store.borrow_mut();
                t.add(&p.map(|v| v as f32), i as u32).unwrap();
                pts.push(*p);
                let r = t
                    .query(&q.map(|v| v as f32))
                    .nearest_one::<SquaredEuclidean<f32>>()
                    .execute();
                distance(&pts[r.item as usize], q)
            },
        );

        let t64 = std::cell::RefCell::new(MutableKdTree::<f64, ARM_DOF>::default());
        let (k64, c2) = run(
            n,
            reps,
            || {
                *t64.borrow_mut() = MutableKdTree::<f64, ARM_DOF>::default();
                pts_store.borrow_mut().clear();
            },
            |p, q, i| {
                let mut t = t64.borrow_mut();
                let mut pts = pts_store.borrow_mut();
                t.add(p, i as u32).unwrap();
                pts.push(*p);
                let r = t.query(q).nearest_one::<SquaredEuclidean<f64>>().execute();
                distance(&pts[r.item as usize], q)
            },
        );
        // f32 ranking may pick a point within rounding of the true nearest.
        assert!(
            (c0 - c2).abs() < 1e-3 && (c1 - c2).abs() < 1e-3,
            "{c0} {c1} {c2}"
        );
        println!("{n:>7} {brute:>14.0} {k32:>14.0} {k64:>14.0}");
    }
}
