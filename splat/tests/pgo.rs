//! Pose-graph optimisation: a noisy 600-pose SE(3) loop with loop closures converges to within
//! the noise of the truth with a χ² near its expectation and a cost that never rises; position
//! priors with full covariance pull a graph into place; g2o write → read is the identity and
//! malformed lines are reported with their number. Files as public collections have them: a
//! non-SPD information block (repaired with a warning, refused under strict), a missing odometry
//! edge (two components, each anchored), an all-identity start (LM stalls; chordal and odometry
//! initialisation rescue it), SE(2) files and duplicate edges.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use nalgebra::{Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use splat::lie::{Pose, retract};
use splat::pgo::{self, LmParams, PoseGraph, Robust, g2o};

use splat::rng::Lcg as Rng;

/// Truth: two laps of a 10 m circle with a gentle height wave; 300 poses per lap.
fn truth(n: usize) -> Vec<Pose> {
    (0..n)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / 300.0;
            Pose::from_parts(
                Translation3::new(10.0 * a.cos(), 10.0 * a.sin(), 1.5 + 0.3 * (3.0 * a).sin()),
                UnitQuaternion::from_euler_angles(
                    0.1 * (2.0 * a).sin(),
                    0.0,
                    a + std::f64::consts::FRAC_PI_2,
                ),
            )
        })
        .collect()
}

const SIGMA_T: f64 = 0.02;
const SIGMA_R: f64 = 0.002;

fn information() -> Matrix6<f64> {
    // Rotation information is for g2o's q_xyz error, about half the rotation vector.
    let mut info = Matrix6::zeros();
    for k in 0..3 {
        info[(k, k)] = 1.0 / (SIGMA_T * SIGMA_T);
        info[(k + 3, k + 3)] = 4.0 / (SIGMA_R * SIGMA_R);
    }
    info
}

fn noisy(z: &Pose, rng: &mut Rng) -> Pose {
    let n = Vector6::new(
        SIGMA_T * rng.normal(),
        SIGMA_T * rng.normal(),
        SIGMA_T * rng.normal(),
        SIGMA_R * rng.normal(),
        SIGMA_R * rng.normal(),
        SIGMA_R * rng.normal(),
    );
    retract(z, &n)
}

/// Odometry chain plus loop closures between the laps; initial estimate from the odometry.
fn loop_graph(n: usize, rng: &mut Rng) -> (PoseGraph, Vec<Pose>) {
    let gt = truth(n);
    let mut g = PoseGraph::new();
    let mut est = gt[0];
    let mut odo = Vec::new();
    for i in 0..n - 1 {
        odo.push(noisy(&(gt[i].inverse() * gt[i + 1]), rng));
    }
    for i in 0..n {
        g.add_vertex(i, est).unwrap();
        if i + 1 < n {
            est *= odo[i];
        }
    }
    for (i, z) in odo.into_iter().enumerate() {
        g.add_edge(i, i + 1, z, information(), Robust::None)
            .unwrap();
    }
    for i in (0..n - 300).step_by(5) {
        let j = i + 300;
        let z = noisy(&(gt[i].inverse() * gt[j]), rng);
        g.add_edge(i, j, z, information(), Robust::None).unwrap();
    }
    (g, gt)
}

fn rmse(g: &PoseGraph, gt: &[Pose]) -> f64 {
    let s: f64 = g
        .vertices
        .iter()
        .zip(gt)
        .map(|(v, t)| (v.pose.translation.vector - t.translation.vector).norm_squared())
        .sum();
    (s / gt.len() as f64).sqrt()
}

#[test]
fn noisy_loop_converges_to_within_the_noise() {
    let mut rng = Rng::new(11);
    let n = 600;
    let (mut g, gt) = loop_graph(n, &mut rng);
    let before = rmse(&g, &gt);
    // χ² of the truth itself: what the noise alone costs.
    let mut at_truth = g.clone();
    for (v, t) in at_truth.vertices.iter_mut().zip(&gt) {
        v.pose = *t;
    }
    let chi2_truth = at_truth.chi2();
    let r = pgo::optimize(&mut g, &LmParams::default()).unwrap();
    let after = rmse(&g, &gt);
    let dof = 6 * g.edges.len() - 6 * (n - 1);
    println!(
        "loop {n} poses, {} edges: rmse {before:.3} -> {after:.4} m, chi2 {:.1} -> {:.1} (dof {dof}; truth {chi2_truth:.1}), {} iterations, {:.3} s",
        g.edges.len(),
        r.initial_chi2,
        r.final_chi2,
        r.iterations,
        r.seconds
    );
    assert!(r.gauge_fixed_first);
    assert!(before > 0.2, "the test needs drift to remove: {before}");
    // Within the noise: the optimum explains the data at least as well as the truth does, the
    // truth's χ² is what 6 m noisy residuals cost, and the error left is a few noise steps.
    assert!(
        r.final_chi2 <= chi2_truth,
        "{} > {chi2_truth}",
        r.final_chi2
    );
    let m = 6.0 * g.edges.len() as f64;
    assert!(
        chi2_truth > 0.8 * m && chi2_truth < 1.2 * m,
        "{chi2_truth} vs {m}"
    );
    assert!(after < before / 5.0);
    // At the optimum χ² is near its expectation (dof), far below the initial value.
    assert!(
        r.final_chi2 > 0.5 * dof as f64 && r.final_chi2 < 1.5 * dof as f64,
        "chi2 {}",
        r.final_chi2
    );
    for w in r.cost_history.windows(2) {
        assert!(w[1] <= w[0], "cost rose: {:?}", r.cost_history);
    }
    // Converged: another run does not move.
    let r2 = pgo::optimize(&mut g, &LmParams::default()).unwrap();
    assert!((r2.initial_chi2 - r2.final_chi2).abs() <= 1e-6 * r2.initial_chi2);
}

#[test]
fn robust_kernels_downweight_a_wrong_loop_closure() {
    let mut rng = Rng::new(5);
    let n = 400;
    let (clean, gt) = loop_graph(n, &mut rng);
    let mut reference = clean.clone();
    pgo::optimize(&mut reference, &LmParams::default()).unwrap();
    // A grossly wrong closure: 3 m off.
    let bad = Pose::from_parts(Translation3::new(3.0, 0.0, 0.0), UnitQuaternion::identity());
    let mut g = clean.clone();
    g.add_edge(
        20,
        320,
        gt[20].inverse() * gt[320] * bad,
        information(),
        Robust::None,
    )
    .unwrap();
    let mut plain = g.clone();
    pgo::optimize(&mut plain, &LmParams::default()).unwrap();
    // Kernels scaled to the Mahalanobis norm of a good 6-D residual (about 2.4).
    let robust = |kernel: Robust| {
        let mut r = g.clone();
        for e in &mut r.edges {
            e.robust = kernel;
        }
        pgo::optimize(&mut r, &LmParams::default()).unwrap();
        r
    };
    let huber = robust(Robust::Huber(3.0));
    let cauchy = robust(Robust::Cauchy(5.0));
    // Distance from the optimum without the wrong edge.
    let dist = |a: &PoseGraph| {
        let s: f64 = a
            .vertices
            .iter()
            .zip(&reference.vertices)
            .map(|(x, y)| (x.pose.translation.vector - y.pose.translation.vector).norm_squared())
            .sum();
        (s / n as f64).sqrt()
    };
    let (dp, dh, dc) = (dist(&plain), dist(&huber), dist(&cauchy));
    println!(
        "wrong closure: distance from the clean optimum: least squares {dp:.4} m, Huber {dh:.4} m, Cauchy {dc:.4} m"
    );
    assert!(dp > 0.05, "{dp}");
    assert!(
        dh < 0.3 * dp && dc < 0.3 * dp,
        "Huber {dh}, Cauchy {dc} vs {dp}"
    );
}

#[test]
fn position_priors_with_covariance_anchor_the_graph() {
    // Three vertices, odometry only, and anisotropic position priors: the estimate moves to the
    // priors, most along the axis with the smallest variance.
    let mut g = PoseGraph::new();
    for i in 0..3 {
        g.add_vertex(i, Pose::translation(i as f64, 0.0, 0.0))
            .unwrap();
    }
    let info = Matrix6::identity() * 1e4;
    for i in 0..2 {
        g.add_edge(
            i,
            i + 1,
            Pose::translation(1.0, 0.0, 0.0),
            info,
            Robust::None,
        )
        .unwrap();
    }
    let cov = Matrix3::from_diagonal(&Vector3::new(1e-4, 1e-4, 1e-4));
    for i in 0..3 {
        g.add_position_prior(
            i,
            Vector3::new(i as f64 + 5.0, 2.0, -1.0),
            cov,
            Robust::None,
        )
        .unwrap();
    }
    let r = pgo::optimize(&mut g, &LmParams::default()).unwrap();
    assert!(!r.gauge_fixed_first, "priors fix the gauge");
    for (i, v) in g.vertices.iter().enumerate() {
        let want = Vector3::new(i as f64 + 5.0, 2.0, -1.0);
        assert!(
            (v.pose.translation.vector - want).norm() < 1e-6,
            "{}",
            v.pose.translation.vector
        );
    }
    // A covariance that is not positive definite is refused.
    let bad = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0));
    assert!(
        g.add_position_prior(0, Vector3::zeros(), bad, Robust::None)
            .is_err()
    );
}

#[test]
fn g2o_round_trip_is_the_identity() {
    let mut rng = Rng::new(3);
    let (mut g, _) = loop_graph(320, &mut rng);
    g.vertices[0].fixed = true;
    let text = g2o::write(&g);
    let back = g2o::read(&text, Robust::None).unwrap();
    assert_eq!(back.vertices.len(), g.vertices.len());
    assert_eq!(back.edges.len(), g.edges.len());
    for (a, b) in g.vertices.iter().zip(&back.vertices) {
        assert_eq!((a.id, a.fixed), (b.id, b.fixed));
        assert_eq!(a.pose.translation, b.pose.translation);
        assert_eq!(a.pose.rotation, b.pose.rotation);
    }
    for (a, b) in g.edges.iter().zip(&back.edges) {
        assert_eq!((a.from, a.to), (b.from, b.to));
        assert_eq!(a.information, b.information);
        assert_eq!(a.measurement.translation, b.measurement.translation);
    }
    assert_eq!(g2o::write(&back), text);
}

#[test]
fn g2o_reads_the_format_and_names_bad_lines() {
    // Hand-written from g2o's format: the quaternion (qx qy qz qw) is normalised on read.
    let text = "\
# a comment
VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1
VERTEX_SE3:QUAT 1 1 0 0 0 0 0 2
EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400
FIX 0
";
    let g = g2o::read(text, Robust::None).unwrap();
    assert_eq!(g.vertices.len(), 2);
    assert!(g.vertices[0].fixed);
    assert!((g.vertices[1].pose.rotation.quaternion().w - 1.0).abs() < 1e-12);
    assert_eq!(g.edges[0].information[(3, 3)], 400.0);
    assert_eq!(g.edges[0].information[(0, 0)], 100.0);

    let cases = [
        (
            "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 0 0 x 0 0 0 1\n",
            "line 2",
            "`x`",
        ),
        (
            "VERTEX_SE3:QUAT 0 0 0 0 0 0 1\n",
            "line 1",
            "needs 7 numbers",
        ),
        (
            "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nEDGE_SE3:QUAT 0 7 0 0 0 0 0 0 1 1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 1 0 1\n",
            "line 2",
            "unknown vertex 7",
        ),
        (
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE3 1 0 0 0\n",
            "line 2",
            "unsupported",
        ),
        ("VERTEX_SE2 0 0 0\n", "line 1", "needs 3 numbers"),
        (
            "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 0\n",
            "line 1",
            "zero quaternion",
        ),
    ];
    for (text, line, what) in cases {
        let e = g2o::read(text, Robust::None).unwrap_err().to_string();
        assert!(e.contains(line) && e.contains(what), "{e}");
    }
}

#[test]
fn benchmark_files_parse_and_improve() {
    // The shared benchmark graphs: parse, and a few iterations lower χ² by orders of magnitude.
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/datasets/g2o");
    let path = std::path::Path::new(dir).join("parking-garage.g2o");
    let text = std::fs::read_to_string(&path)
        .expect("shared/datasets/g2o/parking-garage.g2o beside the repository");
    let mut g = g2o::read(&text, Robust::None).unwrap();
    assert_eq!((g.vertices.len(), g.edges.len()), (1661, 6275));
    let r = pgo::optimize(&mut g, &LmParams::default()).unwrap();
    println!(
        "parking-garage: chi2 {:.4e} -> {:.6} in {} iterations",
        r.initial_chi2, r.final_chi2, r.iterations
    );
    assert!(r.final_chi2 < 1.3 && r.final_chi2 > 1.2, "{}", r.final_chi2);
}

#[test]
fn the_optimum_does_not_depend_on_the_thread_count() {
    // The linearisation runs over factors and block columns in parallel; every sum is taken in
    // factor order, so one thread and four give the same bits (resume and the kill -9 check
    // rely on runs being reproducible).
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/datasets/g2o");
    let text = std::fs::read_to_string(std::path::Path::new(dir).join("parking-garage.g2o"))
        .expect("shared/datasets/g2o/parking-garage.g2o beside the repository");
    let solve = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut g = g2o::read(&text, Robust::None).unwrap();
            let r = pgo::optimize(&mut g, &LmParams::default()).unwrap();
            (r.iterations, g2o::write(&g))
        })
    };
    let (one, four) = (solve(1), solve(4));
    assert_eq!(one.0, four.0);
    assert!(
        one.1 == four.1,
        "the optimised graphs differ between 1 and 4 threads"
    );
}

/// A g2o text of `poses` with odometry edges (and the loop edge last → first when `close`),
/// each with information diag(100, 100, 100, 400, 400, 400); vertices at `start` (or the truth).
fn g2o_text(poses: &[Pose], close: bool, start: Option<Pose>, skip_edge: Option<usize>) -> String {
    let mut out = String::new();
    let push = |out: &mut String, p: &Pose| {
        let t = p.translation.vector;
        let q = p.rotation.quaternion();
        out.push_str(&format!(
            "{} {} {} {} {} {} {}",
            t.x, t.y, t.z, q.i, q.j, q.k, q.w
        ));
    };
    for (i, p) in poses.iter().enumerate() {
        out.push_str(&format!("VERTEX_SE3:QUAT {i} "));
        push(&mut out, &start.unwrap_or(*p));
        out.push('\n');
    }
    let n = poses.len();
    let mut pairs: Vec<(usize, usize)> = (0..n - 1).map(|i| (i, i + 1)).collect();
    if close {
        pairs.push((n - 1, 0));
    }
    for (k, (i, j)) in pairs.into_iter().enumerate() {
        if Some(k) == skip_edge {
            continue;
        }
        out.push_str(&format!("EDGE_SE3:QUAT {i} {j} "));
        push(&mut out, &(poses[i].inverse() * poses[j]));
        out.push_str(" 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400\n");
    }
    out
}

/// 24 poses around a 4 m circle, turning a full revolution (rotations far from the identity).
fn circle(n: usize) -> Vec<Pose> {
    (0..n)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            Pose::from_parts(
                Translation3::new(4.0 * a.cos(), 4.0 * a.sin(), 0.2 * a.sin()),
                UnitQuaternion::from_euler_angles(
                    0.2 * a.cos(),
                    0.1,
                    a + std::f64::consts::FRAC_PI_2,
                ),
            )
        })
        .collect()
}

fn max_position_error(g: &PoseGraph, truth: &[Pose]) -> f64 {
    // Both are anchored at vertex 0's pose.
    let a = truth[0] * g.vertices[0].pose.inverse();
    g.vertices
        .iter()
        .zip(truth)
        .map(|(v, t)| ((a * v.pose).translation.vector - t.translation.vector).norm())
        .fold(0.0, f64::max)
}

#[test]
fn a_non_spd_information_block_is_repaired_with_a_warning_or_refused_when_strict() {
    let truth = circle(12);
    let text = g2o_text(&truth, true, None, None);
    // Line 15 is the third edge: make its information indefinite (one negative eigenvalue).
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    assert!(lines[14].starts_with("EDGE_SE3:QUAT 2 3"));
    lines[14] = lines[14].replace(" 400 0 0 400 0 400", " 400 0 0 400 0 -5");
    let bad = lines.join("\n");
    let (mut g, report) = g2o::read_with(&bad, &g2o::ReadOptions::default()).unwrap();
    assert_eq!(report.repaired, vec![15]);
    assert_eq!(report.warnings.len(), 1);
    assert!(
        report.warnings[0].contains("lines 15") && report.warnings[0].contains("nearest SPD"),
        "{:?}",
        report.warnings
    );
    let e = &g.edges[2].information;
    assert!(e.symmetric_eigen().eigenvalues.min() > 0.0);
    // Noise-free measurements from the truth: the optimum is the truth (χ² 0).
    let r = pgo::optimize(&mut g, &LmParams::default()).unwrap();
    assert!(r.final_chi2 < 1e-12, "{r:?}");
    let strict = g2o::ReadOptions {
        strict: true,
        ..Default::default()
    };
    let e = g2o::read_with(&bad, &strict).unwrap_err();
    assert_eq!(e.line, 15);
    assert!(e.to_string().contains("--strict"), "{e}");
}

#[test]
fn missing_odometry_edges_leave_components_that_are_each_anchored() {
    let truth = circle(12);
    // Without edge 5 (5 → 6) and without the loop closure: two chains.
    let text = g2o_text(&truth, false, None, Some(5));
    let mut g = g2o::read(&text, Robust::None).unwrap();
    // Perturb every vertex so the optimiser has work in both components.
    for (k, v) in g.vertices.iter_mut().enumerate() {
        let d = Vector6::new(0.05, -0.03, 0.02, 0.02, -0.01, 0.03) * ((k % 3) as f64 - 1.0);
        v.pose = retract(&v.pose, &d);
    }
    assert_eq!(pgo::init::components(&g).len(), 2);
    let r = pgo::optimize(&mut g, &LmParams::default()).unwrap();
    assert_eq!(r.components, 2);
    assert_eq!(r.gauge_held.len(), 2, "{r:?}");
    assert!(r.final_chi2 < 1e-10, "{r:?}");
}

#[test]
fn an_all_identity_start_is_rescued_by_chordal_and_odometry_initialisation() {
    let truth = circle(24);
    let text = g2o_text(&truth, true, Some(Pose::identity()), None);
    let g0 = g2o::read(&text, Robust::None).unwrap();
    assert!(pgo::init::all_same_pose(&g0));
    let mut from_file = g0.clone();
    let file = pgo::optimize(&mut from_file, &LmParams::default()).unwrap();
    let mut chordal = g0.clone();
    pgo::init::init_chordal(&mut chordal).unwrap();
    // Noise-free: the chordal estimate is already the truth (up to the anchor), before any LM.
    assert!(
        max_position_error(&chordal, &truth) < 1e-6,
        "{}",
        max_position_error(&chordal, &truth)
    );
    let r = pgo::optimize(&mut chordal, &LmParams::default()).unwrap();
    assert!(r.final_chi2 < 1e-12 && max_position_error(&chordal, &truth) < 1e-6);
    // LM from the all-identity start stalls far from the truth: the initialisation rescues it.
    assert!(
        file.final_chi2 > 1.0 && max_position_error(&from_file, &truth) > 1.0,
        "{file:?}"
    );
    let mut odo = g0.clone();
    pgo::init::init_odometry(&mut odo);
    let r2 = pgo::optimize(&mut odo, &LmParams::default()).unwrap();
    assert!(r2.final_chi2 < 1e-12, "{r2:?}");
    println!(
        "identity start: LM from the file {} iterations, chi2 {:.3e} (max position error {:.3} m); chordal {} iterations; odometry {} iterations",
        file.iterations,
        file.final_chi2,
        max_position_error(&from_file, &truth),
        r.iterations,
        r2.iterations
    );
}

#[test]
fn se2_files_read_optimise_and_write_back_as_se2() {
    // A square of 4 poses with a loop closure; vertex 2 perturbed.
    let text = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 1.5707963267948966\nVERTEX_SE2 2 1.2 0.9 3.0\nVERTEX_SE2 3 0 1 -1.5707963267948966\n\
EDGE_SE2 0 1 1 0 1.5707963267948966 100 0 0 100 0 1000\n\
EDGE_SE2 1 2 1 0 1.5707963267948966 100 0 0 100 0 1000\n\
EDGE_SE2 2 3 1 0 1.5707963267948966 100 0 0 100 0 1000\n\
EDGE_SE2 3 0 1 0 1.5707963267948966 100 0 0 100 0 1000\n\
EDGE_SE2 3 0 1 0 1.5707963267948966 100 0 0 100 0 1000\n";
    let (mut g, report) = g2o::read_with(text, &g2o::ReadOptions::default()).unwrap();
    assert!(report.planar);
    assert_eq!(report.duplicates, vec![9], "the repeated 3 → 0 edge");
    let r = pgo::optimize(
        &mut g,
        &LmParams {
            objective: pgo::Objective::LogMap,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(r.final_chi2 < 1e-10, "{r:?}");
    let p2 = g.vertices[2].pose;
    assert!(
        (p2.translation.vector - Vector3::new(1.0, 1.0, 0.0)).norm() < 1e-6,
        "{p2:?}"
    );
    assert!((p2.rotation.euler_angles().2.abs() - std::f64::consts::PI).abs() < 1e-6);
    let out = g2o::write_se2(&g);
    assert!(out.starts_with("VERTEX_SE2 0 ") && out.contains("EDGE_SE2 3 0 "));
    let (back, rep) = g2o::read_with(&out, &g2o::ReadOptions::default()).unwrap();
    assert!(rep.planar && back.vertices.len() == 4 && back.edges.len() == 5);
    assert!((back.vertices[2].pose.translation.vector - p2.translation.vector).norm() < 1e-12);
    // Mixed dimensions are refused, naming the line.
    let mixed = format!("{text}VERTEX_SE3:QUAT 9 0 0 0 0 0 0 1\n");
    let e = g2o::read(&mixed, Robust::None).unwrap_err();
    assert!(e.to_string().contains("mixes"), "{e}");
}

/// A factor kind the graph's core does not know, added through the seam: a position fix p of
/// vertex i measured in an unknown frame F (itself a vertex): r = R_Fᵀ (t_i − t_F) − p, as radio
/// fixes in the base stations' frame are before the alignment is known.
#[derive(Debug)]
struct PositionInFrame {
    vertex: usize,
    frame: usize,
    position: Vector3<f64>,
    information: Matrix3<f64>,
}

impl pgo::factor::Factor for PositionInFrame {
    fn vertices(&self) -> (usize, Option<usize>) {
        (self.vertex, Some(self.frame))
    }
    fn linearize(&self, poses: &[Pose], _: pgo::Objective) -> pgo::factor::Linearized {
        let (t, f) = (&poses[0], &poses[1]);
        let rf = f.rotation.to_rotation_matrix().into_inner();
        let local = rf.transpose() * (t.translation.vector - f.translation.vector);
        let mut residual = Vector6::zeros();
        residual
            .fixed_rows_mut::<3>(0)
            .copy_from(&(local - self.position));
        let mut ji = Matrix6::zeros();
        ji.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(rf.transpose() * t.rotation.to_rotation_matrix().into_inner()));
        let mut jf = Matrix6::zeros();
        jf.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-Matrix3::identity()));
        jf.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&splat::lie::skew(&local));
        let mut information = Matrix6::zeros();
        information
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.information);
        pgo::factor::Linearized {
            residual,
            jacobians: [ji, jf],
            information,
        }
    }
}

#[test]
fn factor_jacobians_match_finite_differences() {
    use pgo::factor::check_jacobians;
    let a = Pose::from_parts(
        Translation3::new(0.3, -1.0, 2.0),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
    );
    let b = Pose::from_parts(
        Translation3::new(1.2, 0.4, 1.5),
        UnitQuaternion::from_euler_angles(-0.5, 0.4, 2.6),
    );
    let z = Pose::from_parts(
        Translation3::new(0.8, 1.1, -0.4),
        UnitQuaternion::from_euler_angles(0.2, 0.1, 1.3),
    );
    let mut g = PoseGraph::new();
    g.add_vertex(0, a).unwrap();
    g.add_vertex(1, b).unwrap();
    g.add_edge(0, 1, z, Matrix6::identity(), Robust::None)
        .unwrap();
    g.add_pose_prior(0, b, Matrix6::identity(), Robust::None)
        .unwrap();
    g.add_position_prior(
        1,
        Vector3::new(1.0, 2.0, 3.0),
        Matrix3::identity(),
        Robust::None,
    )
    .unwrap();
    g.add_factor(std::sync::Arc::new(PositionInFrame {
        vertex: 0,
        frame: 1,
        position: Vector3::new(0.1, 0.2, 0.3),
        information: Matrix3::identity(),
    }))
    .unwrap();
    for objective in [pgo::Objective::G2o, pgo::Objective::LogMap] {
        for f in g.factors() {
            let (i, j) = f.vertices();
            let mut poses = vec![g.vertices[i].pose];
            if let Some(j) = j {
                poses.push(g.vertices[j].pose);
            }
            let e = check_jacobians(f, &poses, objective, 1e-6);
            assert!(e < 1e-6, "{f:?} {objective:?}: {e}");
        }
    }
}

#[test]
fn a_new_factor_kind_joins_through_the_seam_and_recovers_an_unknown_frame() {
    // Truth: 30 poses on a circle; the radio frame F is rotated 0.4 rad about z and shifted.
    let truth = circle(30);
    let f_true = Pose::from_parts(
        Translation3::new(2.0, -1.0, 0.5),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4),
    );
    let mut rng = Rng::new(3);
    let mut g = PoseGraph::new();
    for (i, p) in truth.iter().enumerate() {
        g.add_vertex(i, *p).unwrap();
    }
    // The frame vertex starts at the identity: 0.4 rad and 2.3 m off.
    let frame = g.add_vertex(1000, Pose::identity()).unwrap();
    let mut info = Matrix6::identity() * 1e4;
    info.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(Matrix3::identity() * 4e4));
    for i in 0..truth.len() - 1 {
        g.add_edge(
            i,
            i + 1,
            truth[i].inverse() * truth[i + 1],
            info,
            Robust::None,
        )
        .unwrap();
    }
    // The trajectory's own gauge: its first pose is known.
    g.add_pose_prior(0, truth[0], Matrix6::identity() * 1e6, Robust::None)
        .unwrap();
    for (i, p) in truth.iter().enumerate() {
        let local = f_true.inverse() * nalgebra::Point3::from(p.translation.vector);
        let noisy = local.coords + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.02;
        g.add_factor(std::sync::Arc::new(PositionInFrame {
            vertex: i,
            frame,
            position: noisy,
            information: Matrix3::identity() / (0.02 * 0.02),
        }))
        .unwrap();
    }
    let r = pgo::optimize(&mut g, &LmParams::default()).unwrap();
    let f = g.vertices[frame].pose;
    let dt = (f.translation.vector - f_true.translation.vector).norm();
    let da = f.rotation.angle_to(&f_true.rotation);
    // 30 fixes of 2 cm noise on a 4 m circle: a few centimetres and milliradians (from 2.3 m, 0.4 rad).
    assert!(
        dt < 0.05 && da < 0.015,
        "frame off by {dt} m, {da} rad ({r:?})"
    );
    assert_eq!(g.extra.0.len(), 30);
    // The writer keeps the graph's own factors only (the seam does not touch it).
    assert!(!g2o::write(&g).contains("1000 0"));
}
