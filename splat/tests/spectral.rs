//! Graph spectra and SA-PGO: Fiedler values of path and cycle graphs against their closed forms,
//! two cliques joined by one edge (small λ₂, the Fiedler vector separates them), dense and
//! shift-invert Lanczos agreeing to 1e-8 on random graphs; spectral signatures; and the
//! connectivity check on a trajectory with a weakly connected segment, where SA-PGO adds edges
//! across the cut and beats plain PGO on the same graph.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use nalgebra::{Matrix6, Translation3, UnitQuaternion, Vector6};
use splat::lie::{Pose, retract};
use splat::pgo::{self, LmParams, PoseGraph, Robust};
use splat::spectral::{
    self, LanczosParams, SaPgoParams, SpectralParams, WeightedGraph, fiedler_dense, fiedler_lanczos,
};
use std::f64::consts::PI;

fn path(n: usize) -> WeightedGraph {
    WeightedGraph {
        n,
        edges: (0..n - 1).map(|i| (i, i + 1, 1.0)).collect(),
    }
}

fn cycle(n: usize) -> WeightedGraph {
    WeightedGraph {
        n,
        edges: (0..n).map(|i| (i, (i + 1) % n, 1.0)).collect(),
    }
}

#[test]
fn path_and_cycle_match_closed_forms() {
    for n in [5, 17, 60] {
        let g = path(n);
        let evs = g
            .normalized_laplacian()
            .self_adjoint_eigenvalues(faer::Side::Lower)
            .unwrap();
        for (k, ev) in evs.iter().enumerate() {
            let want = 1.0 - (PI * k as f64 / (n - 1) as f64).cos();
            assert!((ev - want).abs() < 1e-10, "path {n}, k {k}: {ev} vs {want}");
        }
        let want = 1.0 - (PI / (n - 1) as f64).cos();
        assert!((fiedler_dense(&g).unwrap().value - want).abs() < 1e-12);
        assert!(
            (fiedler_lanczos(&g, &LanczosParams::default())
                .unwrap()
                .value
                - want)
                .abs()
                < 1e-10
        );

        let c = cycle(n);
        let mut evs = c
            .normalized_laplacian()
            .self_adjoint_eigenvalues(faer::Side::Lower)
            .unwrap();
        let mut want: Vec<f64> = (0..n)
            .map(|k| 1.0 - (2.0 * PI * k as f64 / n as f64).cos())
            .collect();
        want.sort_by(f64::total_cmp);
        evs.sort_by(f64::total_cmp);
        for (a, b) in evs.iter().zip(&want) {
            assert!((a - b).abs() < 1e-10, "cycle {n}: {a} vs {b}");
        }
        let l2 = 1.0 - (2.0 * PI / n as f64).cos();
        assert!(
            (fiedler_lanczos(&c, &LanczosParams::default())
                .unwrap()
                .value
                - l2)
                .abs()
                < 1e-10
        );
    }
}

#[test]
fn two_cliques_joined_by_one_edge_are_split_by_the_fiedler_vector() {
    let k = 10;
    let mut edges = Vec::new();
    for off in [0, k] {
        for i in 0..k {
            for j in i + 1..k {
                edges.push((off + i, off + j, 1.0));
            }
        }
    }
    edges.push((k - 1, k, 1.0));
    let g = WeightedGraph { n: 2 * k, edges };
    let f = fiedler_dense(&g).unwrap();
    assert!(f.value < 0.05, "lambda2 {}", f.value);
    let side: Vec<bool> = f.vector.iter().map(|v| *v > 0.0).collect();
    assert!(side[..k].iter().all(|s| *s == side[0]) && side[k..].iter().all(|s| *s != side[0]));
    let fl = fiedler_lanczos(&g, &LanczosParams::default()).unwrap();
    assert!((fl.value - f.value).abs() < 1e-10);
    // Disconnected: λ₂ = 0.
    let mut g2 = g.clone();
    g2.edges.pop();
    assert!(fiedler_dense(&g2).unwrap().value.abs() < 1e-12);
    assert!(
        fiedler_lanczos(&g2, &LanczosParams::default())
            .unwrap()
            .value
            .abs()
            < 1e-9
    );
}

#[test]
fn dense_and_lanczos_agree_on_random_graphs() {
    let mut s = splat::rng::Lcg::new(99);
    let mut rnd = || s.uniform();
    for _trial in 0..5 {
        let n = 200;
        // A ring (connected) plus random chords, random weights.
        let mut edges: Vec<(usize, usize, f64)> =
            (0..n).map(|i| (i, (i + 1) % n, 0.5 + rnd())).collect();
        for _ in 0..150 {
            let (i, j) = ((rnd() * n as f64) as usize, (rnd() * n as f64) as usize);
            if i != j {
                edges.push((i, j, 0.1 + rnd()));
            }
        }
        let g = WeightedGraph { n, edges };
        let d = fiedler_dense(&g).unwrap();
        let l = fiedler_lanczos(&g, &LanczosParams::default()).unwrap();
        assert!(
            (d.value - l.value).abs() < 1e-8,
            "{} vs {}",
            d.value,
            l.value
        );
        let c: f64 = d.vector.iter().zip(&l.vector).map(|(a, b)| a * b).sum();
        assert!(c.abs() > 1.0 - 1e-6, "vectors differ: |cos| = {}", c.abs());
    }
    assert!(
        fiedler_dense(&WeightedGraph {
            n: 1,
            edges: vec![]
        })
        .is_err()
    );
    assert!(
        fiedler_dense(&WeightedGraph {
            n: 3,
            edges: vec![(0, 5, 1.0)]
        })
        .is_err()
    );
}

fn circle_pose(c: (f64, f64), r: f64, a: f64) -> Pose {
    Pose::from_parts(
        Translation3::new(c.0 + r * a.cos(), c.1 + r * a.sin(), 1.4),
        UnitQuaternion::from_euler_angles(0.0, 0.0, a + PI / 2.0),
    )
}

#[test]
fn signatures_follow_the_motion_frequency() {
    // Oscillating sideways at 1/10 vs 1/4 cycles per keyframe: centroids near those frequencies.
    let wobble = |f: f64| -> Vec<Pose> {
        (0..40)
            .map(|i| Pose::translation(0.1 * i as f64, 0.3 * (2.0 * PI * f * i as f64).sin(), 0.0))
            .collect()
    };
    let p = SpectralParams::default();
    let slow = spectral::signatures(&wobble(0.1), &p);
    let fast = spectral::signatures(&wobble(0.25), &p);
    assert!(slow[..p.warmup - 1].iter().all(|s| s.is_none()));
    let (s, f) = (slow[39].unwrap(), fast[39].unwrap());
    assert!(
        (s[1] - 0.1).abs() < 0.03 && (f[1] - 0.25).abs() < 0.03,
        "{s:?} {f:?}"
    );
    assert!(spectral::coherence(Some(&s), Some(&s), &p) > 0.999);
    assert!(spectral::coherence(Some(&s), Some(&f), &p) < 0.1);
}

/// Two rooms walked in rings of 50 keyframes, linked by one (biased) odometry edge.
fn two_rooms() -> (PoseGraph, Vec<Pose>) {
    let mut gt = Vec::new();
    for i in 0..50 {
        gt.push(circle_pose((0.0, 0.0), 2.0, 2.0 * PI * i as f64 / 50.0));
    }
    for i in 0..50 {
        gt.push(circle_pose(
            (4.5, 0.0),
            2.0,
            PI + 2.0 * PI * i as f64 / 50.0,
        ));
    }
    let mut info = Matrix6::zeros();
    for k in 0..3 {
        info[(k, k)] = 1e4;
        info[(k + 3, k + 3)] = 4e4;
    }
    let mut g = PoseGraph::new();
    let bias = Pose::from_parts(
        Translation3::new(0.0, 0.6, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.15),
    );
    let rel = |i: usize, j: usize| gt[i].inverse() * gt[j];
    // Initial estimate: odometry composed through the biased link.
    let mut est = gt[0];
    for i in 0..100 {
        g.add_vertex(i, est).unwrap();
        if i + 1 < 100 {
            let z = if i == 49 {
                rel(49, 50) * bias
            } else {
                rel(i, i + 1)
            };
            est *= z;
        }
    }
    for room in [0, 50] {
        for i in 0..50 {
            for k in 1..=3 {
                let (a, b) = (room + i, room + (i + k) % 50);
                g.add_edge(a, b, rel(a, b), info, Robust::None).unwrap();
            }
        }
    }
    g.add_edge(49, 50, rel(49, 50) * bias, info, Robust::None)
        .unwrap();
    (g, gt)
}

fn rmse(g: &PoseGraph, gt: &[Pose]) -> f64 {
    (g.vertices
        .iter()
        .zip(gt)
        .map(|(v, t)| (v.pose.translation.vector - t.translation.vector).norm_squared())
        .sum::<f64>()
        / gt.len() as f64)
        .sqrt()
}

/// Plain PGO's own loop search under the same verifier and budget: the `budget` closest pairs
/// of the estimate that no edge joins yet, each offered to the verifier; the accepted ones added.
fn plain_loop_search(
    g: &mut PoseGraph,
    budget: usize,
    verify: &mut dyn FnMut(usize, usize) -> Option<(Pose, Matrix6<f64>)>,
) -> usize {
    let n = g.vertices.len();
    let joined: std::collections::HashSet<(usize, usize)> = g
        .edges
        .iter()
        .map(|e| (e.from.min(e.to), e.from.max(e.to)))
        .collect();
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            if !joined.contains(&(a, b)) {
                let d = (g.vertices[a].pose.translation.vector
                    - g.vertices[b].pose.translation.vector)
                    .norm();
                pairs.push((d, a, b));
            }
        }
    }
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut added = 0;
    for &(_, a, b) in pairs.iter().take(budget) {
        if let Some((z, info)) = verify(a, b) {
            g.add_edge(a, b, z, info, Robust::None).unwrap();
            added += 1;
        }
    }
    added
}

#[test]
fn sa_pgo_closes_a_weak_link_and_beats_plain_pgo_on_the_same_budget() {
    let (graph, gt) = two_rooms();
    let mut info = Matrix6::zeros();
    for k in 0..3 {
        info[(k, k)] = 1e4;
        info[(k + 3, k + 3)] = 4e4;
    }
    // The front end's check, the same for both: accept a candidate when the two keyframes truly
    // overlap (within 2.5 m), measuring their relative pose with a little noise, as a depth
    // alignment would.
    let measure = |i: usize, j: usize| {
        let rel = gt[i].inverse() * gt[j];
        (rel.translation.vector.norm() < 2.5).then(|| {
            (
                retract(
                    &rel,
                    &Vector6::new(0.005, -0.004, 0.003, 0.001, -0.002, 0.001),
                ),
                info,
            )
        })
    };
    // κ = λ₂ / λ₂(chain of 100): the rings of three-neighbour links put the two-room graph at
    // about 5; τ = 8 asks for more than the one (biased) link between the rooms.
    let params = SaPgoParams {
        tau: 8.0,
        ..Default::default()
    };
    let mut sa = graph.clone();
    let mut calls = 0;
    let mut verify = |i: usize, j: usize, _: &PoseGraph| {
        calls += 1;
        measure(i, j)
    };
    let (lm, report) =
        spectral::sa_pgo(&mut sa, &params, &LmParams::default(), &mut verify).unwrap();
    let sa_err = rmse(&sa, &gt);

    // Plain PGO with the same verifier and the same number of verifier calls.
    let mut plain = graph.clone();
    let plain_added = plain_loop_search(&mut plain, calls, &mut |a, b| measure(a, b));
    pgo::optimize(&mut plain, &LmParams::default()).unwrap();
    let plain_err = rmse(&plain, &gt);
    // Plain PGO given exactly the edges SA-PGO added (the gain is where the edges go).
    let mut same = graph.clone();
    for e in &sa.edges[graph.edges.len()..] {
        same.add_edge(e.from, e.to, e.measurement, e.information, Robust::None)
            .unwrap();
    }
    pgo::optimize(&mut same, &LmParams::default()).unwrap();
    let same_err = rmse(&same, &gt);
    println!(
        "two rooms: kappa {:.2} -> {:.2} (tau {}), {} edges added, {} refused, {calls} verifier calls; rmse plain PGO with its own search on the same budget {plain_err:.3} m ({plain_added} edges), plain PGO with SA-PGO's edges {same_err:.3} m, SA-PGO {sa_err:.3} m",
        report.lambda_before / report.reference,
        report.lambda_after / report.reference,
        params.tau,
        report.added.len(),
        report.rejected.len()
    );
    for line in &report.log {
        println!("  {line}");
    }
    assert!(report.lambda_before / report.reference < params.tau);
    assert!(!report.added.is_empty());
    assert!(report.passed && report.lambda_after / report.reference >= params.tau);
    assert!(lm.is_some());
    assert_eq!(report.weights.len(), sa.edges.len());
    assert!(
        sa_err < 0.5 * plain_err,
        "SA-PGO {sa_err} vs plain PGO on the same budget {plain_err}"
    );
    // The confidence weighting costs nothing against the same edges at full weight.
    assert!(
        sa_err <= 1.1 * same_err,
        "SA-PGO {sa_err} vs plain with its edges {same_err}"
    );

    // With a verifier that refuses everything the check fails and nothing is optimised.
    let mut none = graph.clone();
    let (lm, report) =
        spectral::sa_pgo(&mut none, &params, &LmParams::default(), &mut |_, _, _| {
            None
        })
        .unwrap();
    assert!(lm.is_none() && !report.passed && report.added.is_empty());
    assert_eq!(none, graph);
}

#[test]
fn the_relative_threshold_means_the_same_at_every_size() {
    // An evenly weighted chain has κ = 1 and a cycle κ → 4, at any size; an absolute λ₂ falls
    // as 1/n².
    for n in [10usize, 100, 1000] {
        let chain = spectral::fiedler(&path(n)).unwrap().value / spectral::path_fiedler(n);
        let ring = spectral::fiedler(&cycle(n)).unwrap().value / spectral::path_fiedler(n);
        assert!((chain - 1.0).abs() < 1e-6, "{n}: {chain}");
        assert!(ring > 3.0 && ring <= 4.0 + 1e-9, "{n}: {ring}");
    }
    // A chain of 100 with one link at 2 % confidence falls below the default τ = 0.8 (κ ≈ 0.47);
    // at 50 % it stays above (κ ≈ 0.98).
    for (w, below) in [(0.02, true), (0.5, false)] {
        let mut weak = path(100);
        weak.edges[50].2 = w;
        let k = spectral::fiedler(&weak).unwrap().value / spectral::path_fiedler(100);
        assert_eq!(k < SaPgoParams::default().tau, below, "{w}: {k}");
    }
}

#[test]
fn position_priors_count_as_edges_to_a_ground_node() {
    // The two rooms' weak link keeps λ₂ below τ; position priors on keyframes of both rooms
    // (a radio fix in each) join them through the ground node: λ₂ rises (3.5×) above τ without any
    // added edge, the report gives λ₂ without them, and the optimisation runs.
    let (graph, gt) = two_rooms();
    let params = SaPgoParams {
        tau: 8.0,
        ..Default::default()
    };
    let mut bare = graph.clone();
    let r0 = spectral::check_connectivity(&mut bare, &params, &mut |_, _, _| None).unwrap();
    assert!(r0.lambda_without_priors.is_none());
    assert!(!r0.passed);
    let mut anchored = graph.clone();
    for v in (0..100).step_by(10) {
        let p = gt[v].translation.vector;
        anchored
            .add_position_prior(
                v,
                p,
                nalgebra::Matrix3::identity() * 0.03f64.powi(2),
                Robust::None,
            )
            .unwrap();
    }
    let (lm, r1) = spectral::sa_pgo(
        &mut anchored,
        &params,
        &LmParams::default(),
        &mut |_, _, _| None,
    )
    .unwrap();
    let without = r1.lambda_without_priors.expect("priors present");
    assert!((without - r0.lambda_before).abs() < 1e-9 * r0.lambda_before.max(1e-12));
    assert!(
        r1.lambda_before > 2.0 * without && r1.passed && r1.added.is_empty(),
        "lambda2 with priors {:.3e}, without {without:.3e}",
        r1.lambda_before
    );
    assert!(lm.is_some());
    // The fixes pull the biased second room back: better than the graph alone.
    let mut plain = graph.clone();
    pgo::optimize(&mut plain, &LmParams::default()).unwrap();
    assert!(rmse(&anchored, &gt) < 0.5 * rmse(&plain, &gt));
}
