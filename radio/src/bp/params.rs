//! The filter's parameters, their defaults (2D, the reference's values) and the 3D indoor
//! preset.

use serde::{Deserialize, Serialize};

/// Parameters of the filter. Defaults: the reference implementation's 2D values where they
/// exist (P_d 0.95, one clutter measurement per step per PA, p_s 0.999, 6 undetected VAs,
/// thresholds 0.5 / 1e-4), with fewer particles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BpParams {
    /// Particles per belief (agent and every PVA).
    pub particles: usize,
    /// Probability that an existing VA produces a measurement.
    pub detection_probability: f64,
    /// Probability that a VA persists from one step to the next.
    pub survival_probability: f64,
    /// Mean number of clutter measurements per step per PA (Poisson).
    pub clutter_mean: f64,
    /// Clutter distances are uniform on [0, max_distance] (metres); with angles, directions are
    /// uniform in (az, el) ∈ [−π, π) × [−π/2, π/2].
    pub max_distance: f64,
    /// Half size of the region of interest (a square/cube centred on the origin) over which the
    /// undetected VAs are spread, metres.
    pub roi_half_size: f64,
    /// Expected number of undetected VAs in the region of interest at the start.
    pub undetected_mean: f64,
    /// Expected number of VAs born per step in the region of interest.
    pub birth_mean: f64,
    /// Standard deviation of the agent's driving noise (acceleration), m/s².
    pub driving_noise_std: f64,
    /// Standard deviation of the noise added to PVA particles at each prediction, metres.
    pub anchor_noise_std: f64,
    /// Kernel regularisation of resampled PVA particles, as a fraction of Silverman's bandwidth
    /// times the cloud's own spread (0 turns it off).
    pub anchor_jitter: f64,
    /// Standard deviation added in quadrature to every distance measurement (model error), m.
    pub range_std_floor: f64,
    /// Standard deviation added in quadrature to every angle (model and orientation error), rad.
    pub angle_std_floor: f64,
    /// Existence above which a PVA is reported as a detected VA.
    pub detection_threshold: f64,
    /// Existence below which a PVA is removed.
    pub prune_threshold: f64,
    /// Existence below which a new PVA is not created; a PVA born above it is kept through
    /// its first update whatever its existence, and pruned by `prune_threshold` from then on.
    /// With a birth intensity as low as the reference scenario's (1e-4 VAs per step over the
    /// region), a new PVA starts near 2e-5, under the prune threshold, so without this a VA
    /// whose PVA was lost (a range ring's mirror image that the path later refutes) is never
    /// born again; a real one then rises by the likelihood ratio (about 80 per detection at
    /// σ 0.1 m over 30 m of clutter) and passes the prune threshold at its first update,
    /// while one born from clutter falls by 1 − P_d and goes. A new PVA is created above
    /// min(this, `prune_threshold`); `reference_mode` sets it equal to `prune_threshold`, the
    /// reference's single threshold.
    pub birth_prune_threshold: f64,
    /// Iterations of the data-association message passing at most.
    pub da_max_iterations: usize,
    /// Convergence of the data association: max |log ζ_new / ζ_old|.
    pub da_tolerance: f64,
    /// Pairs (PVA, measurement) further apart than this many predicted standard deviations skip
    /// the per-particle likelihood.
    pub gate_sigma: f64,
    /// PVA particles averaged per agent particle in the message from a PVA to the agent (1 is
    /// the reference's paired estimate; more lowers the variance of the agent weights).
    pub agent_message_samples: usize,
    /// Shuffle PVA particles after each update so that the pairing with agent particles carries
    /// no correlation (false: the reference's behaviour, in which a PVA born around the agent
    /// keeps pulling it back to where it was born).
    pub decorrelate: bool,
    /// PVA particles are resampled when their effective sample size falls below this fraction
    /// of the particle count (1 resamples every step, as the reference does).
    pub resample_ess: f64,
    /// A PVA whose particle cloud spreads more than this (root of the covariance trace, metres)
    /// sends no message to the agent: a VA seen from one place only (a ring in range-only 2D)
    /// says almost nothing about the agent, and its Monte-Carlo message is mostly noise that
    /// drags the agent back towards where the VA was born. `f64::INFINITY`: the reference's
    /// behaviour.
    pub agent_message_max_spread: f64,
    /// Kernel regularisation of the resampled agent particles (position and velocity), as a
    /// fraction of Silverman's bandwidth times the cloud's spread (0: none, the reference's
    /// behaviour).
    pub agent_jitter: f64,
    /// Floor on the spread of a resampled PVA cloud, as a multiple of the agent's own spread
    /// (per axis; 0: no floor, the reference's behaviour; default 3). A VA is mapped from the agent's
    /// positions, so it is never known better than the agent was; belief propagation forgets
    /// that the agent's errors are correlated over time and would otherwise shrink a VA cloud to
    /// millimetres around wherever the early agent error put it, where it can no longer move
    /// and pulls the agent along.
    pub anchor_spread_floor: f64,
    /// No PVA is born while the agent's per-axis spread exceeds this, metres (None: births
    /// from the first step, the reference's behaviour). A VA born from a spread-out agent
    /// carries the agent's error at birth, and every such VA then pulls the agent back to
    /// where the prior put it (the prior counted once per VA); the physical anchors localise
    /// the agent first.
    pub birth_max_agent_sd: Option<f64>,
    /// Births start at this step at the latest, whatever the agent's spread (with
    /// `birth_max_agent_sd`; a geometry in which the anchors alone never localise the agent
    /// that well still gets a map).
    pub birth_wait_max_steps: usize,
    /// While only the physical anchors inform the agent, an update whose effective sample size
    /// falls below this fraction of the particles is applied in tempered stages (each stage
    /// resamples and regularises at an effective sample size of one half), so that a sharp
    /// first fix (millimetre line-of-sight range, sub-degree angles) against a wide prior
    /// leaves a cloud that covers the posterior instead of the few prior particles nearest
    /// to it. 0: off (the reference's single update).
    pub tempering_ess: f64,
    /// At the first step with angles of arrival, draw half the agent particles around the
    /// positions the measurements imply as lines of sight (importance-weighted, so the
    /// posterior is unchanged): a prior ball of decimetres holds no particle within the
    /// millimetres of a line-of-sight fix, and the fix is then lost (false: the prior's draws
    /// only).
    pub first_fix_proposal: bool,
    /// Gauss–Newton iterations per step of the least-squares refinement of the trajectory and
    /// the detected VAs over the whole history of associated measurements (0: off, the
    /// reference's filter alone). See the `refine` module: belief propagation counts the agent's
    /// errors again at every step, which biases the map; the refinement solves the problem
    /// over the history once and shifts the particle clouds onto the solution.
    pub refine_iterations: usize,
    /// A measurement enters the refinement when its marginal association probability with a
    /// PVA (or the PA) is at least this.
    pub refine_min_probability: f64,
    /// States older than this many steps are held at their last solution in the refinement
    /// (their measurements still inform the VAs); 0: every state is free. The solve carries
    /// every VA's columns through the free states, so its cost per step grows with them: on
    /// the 2D reference scenario (900 steps, 10k particles) with every state free the
    /// refinement took under 1 ms per step in the first 100 steps and 35 ms after step 800,
    /// and the median step over filter seeds 1–5 was 43–46 ms; with a window of 300 steps the
    /// median step is 34 ms, the agent RMSE 5.40 cm (5.32 with every state free) and the final
    /// OSPA per PA 0.032 / 0.035 m (0.015 / 0.022). The default, 300, is longer than the
    /// 200-frame indoor sequences, which it leaves as they were.
    pub refine_window: usize,
    /// Huber threshold of the refinement, in standard deviations of a measurement (beyond
    /// `gate_sigma` a measurement is left out).
    pub refine_huber: f64,
    /// Before each refinement, a stored measurement moves to another VA of its PA that
    /// explains it better by this much in squared whitened residual, within the Huber
    /// threshold (the refinement's `reassociate`: a PVA that took another VA's measurements
    /// early, or died as a mirror image, leaves its history to the VA that explains it); 0:
    /// the filter's associations as made.
    pub refine_reassociate: f64,
    /// Every this many steps (with `refine_reassociate` on), the refinement looks for two VAs
    /// of a PA whose measurements the filter swapped where their ranges crossed, and undoes
    /// the swap when that lowers the pair's robust cost by `refine_swap_gain` (squared
    /// whitened residuals); 0: never.
    pub refine_swap_every: usize,
    /// See `refine_swap_every`.
    pub refine_swap_gain: f64,
    /// A PVA confirmed (existence above `retire_existence`) for at least this many steps stays
    /// in the map as a retired VA when it is pruned (0: forgotten, the reference's behaviour).
    /// Belief propagation's existence models whether a VA is seen now: a wall that leaves view
    /// is pruned within a few steps, while for the map it is still there. On in `indoor_3d`
    /// (30 steps, one second); off in the 2D default, where every VA stays in view, so a
    /// confirmed PVA that dies is a ghost (a range-ring intersection), which the map would keep.
    pub retire_min_steps: usize,
    /// The existence that counts a step towards `retire_min_steps` (above the detection
    /// threshold: a ghost PVA that shares a VA's measurements wavers around one half).
    pub retire_existence: f64,
    /// A retired VA is not reported while a detected PVA of its PA lies closer than this,
    /// metres (the VA back in view, estimated again).
    pub retire_merge_distance: f64,
    /// Seed of every random draw.
    pub seed: u64,
}

impl Default for BpParams {
    fn default() -> Self {
        Self {
            particles: 10_000,
            detection_probability: 0.95,
            survival_probability: 0.999,
            clutter_mean: 1.0,
            max_distance: 30.0,
            roi_half_size: 30.0,
            undetected_mean: 6.0,
            birth_mean: 1e-4,
            driving_noise_std: 0.01,
            anchor_noise_std: 1e-4,
            anchor_jitter: 0.0,
            range_std_floor: 0.0,
            angle_std_floor: 0.0,
            detection_threshold: 0.5,
            prune_threshold: 1e-4,
            birth_prune_threshold: 1e-7,
            da_max_iterations: 1000,
            da_tolerance: 1e-6,
            gate_sigma: 8.0,
            agent_message_samples: 4,
            decorrelate: true,
            resample_ess: 0.5,
            agent_message_max_spread: 1.0,
            agent_jitter: 0.0,
            anchor_spread_floor: 3.0,
            birth_max_agent_sd: None,
            birth_wait_max_steps: 30,
            tempering_ess: 0.1,
            first_fix_proposal: true,
            refine_iterations: 2,
            refine_min_probability: 0.5,
            refine_window: 300,
            refine_huber: 3.0,
            refine_reassociate: 4.0,
            refine_swap_every: 25,
            refine_swap_gain: 25.0,
            retire_min_steps: 0,
            retire_existence: 0.99,
            retire_merge_distance: 0.3,
            seed: 1,
        }
    }
}

impl BpParams {
    /// Defaults for a 3D indoor sequence with range + angle-of-arrival measurements at camera
    /// frame rate (tens of frames per second, a walking or handheld receiver): driving noise
    /// 0.5 m/s² (handheld accelerations are a few tenths of m/s²), a VA region of ±15 m, two
    /// clutter components per frame, P_d 0.9 (an extractor misses weak paths more often than
    /// the 2D reference's 5 %), VA births 0.05 per frame (VAs appear as walls come into view),
    /// model-error floors of 5 mm and 0.01 rad, 2000 particles; VAs born only once the line of
    /// sight has localised the agent to 2 cm per axis (or after 30 frames, one second); VAs
    /// confirmed for a second stay in the map when they leave view.
    pub fn indoor_3d() -> Self {
        Self {
            particles: 2000,
            detection_probability: 0.9,
            clutter_mean: 2.0,
            max_distance: 30.0,
            roi_half_size: 15.0,
            undetected_mean: 6.0,
            birth_mean: 0.05,
            driving_noise_std: 0.5,
            anchor_noise_std: 1e-3,
            range_std_floor: 0.005,
            angle_std_floor: 0.01,
            agent_jitter: 0.5,
            birth_max_agent_sd: Some(0.02),
            birth_wait_max_steps: 30,
            retire_min_steps: 30,
            ..Self::default()
        }
    }
}

impl BpParams {
    /// The reference implementation's algorithmic choices on top of these parameters: the
    /// paired single-sample messages, PVA particles kept in their birth order (no
    /// decorrelation), resampling at every step, every PVA informing the agent, no floor on the
    /// PVA spread, a single (untempered) update, births from the first step.
    pub fn reference_mode(mut self) -> Self {
        self.anchor_spread_floor = 0.0;
        self.tempering_ess = 0.0;
        self.birth_max_agent_sd = None;
        self.agent_message_samples = 1;
        self.decorrelate = false;
        self.resample_ess = 1.0;
        self.agent_message_max_spread = f64::INFINITY;
        self.agent_jitter = 0.0;
        self.refine_iterations = 0;
        self.first_fix_proposal = false;
        self.retire_min_steps = 0;
        self.birth_prune_threshold = self.prune_threshold;
        self
    }
}
