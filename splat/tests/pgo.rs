//! Pose-graph optimisation: a noisy 600-pose SE(3) loop with loop closures converges to within
//! the noise of the truth with a χ² near its expectation and a cost that never rises; position
//! priors with full covariance pull a graph into place; g2o write → read is the identity and
//! malformed lines are reported with their number.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use nalgebra::{Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use splat::lie::{Pose, retract};
use splat::pgo::{self, LmParams, PoseGraph, Robust, g2o};

struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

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
    let mut rng = Rng(11);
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
    let mut rng = Rng(5);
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
    let mut rng = Rng(3);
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
        ("VERTEX_SE2 0 0 0 0\n", "line 1", "unsupported"),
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
