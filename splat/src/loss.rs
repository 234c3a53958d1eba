//! Losses of tracking and mapping, each with its gradient with respect to the rendered images
//! (what the rasterizer's backward pass takes): masked L1 on colour and depth, SSIM, and the
//! local frequency-domain perceptual loss on depth patches.
//!
//! Every function returns `(loss, gradient)`; images are row-major `width × height`.

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;

/// Masked L1 on colour: mean over the masked pixels and the three channels of |r − t|.
/// `mask` (optional) selects pixels; with no pixel selected the loss is 0.
pub fn l1_rgb(
    render: &[[f32; 3]],
    target: &[[f32; 3]],
    mask: Option<&[bool]>,
) -> (f64, Vec<[f32; 3]>) {
    assert_eq!(render.len(), target.len());
    let on = |i: usize| mask.is_none_or(|m| m[i]);
    let count = (0..render.len()).filter(|&i| on(i)).count();
    let mut grad = vec![[0.0f32; 3]; render.len()];
    if count == 0 {
        return (0.0, grad);
    }
    let s = 1.0 / (3 * count) as f64;
    let mut loss = 0.0;
    for i in 0..render.len() {
        if !on(i) {
            continue;
        }
        for c in 0..3 {
            let d = f64::from(render[i][c]) - f64::from(target[i][c]);
            loss += d.abs() * s;
            grad[i][c] = (d.signum() * s) as f32 * f32::from(d != 0.0);
        }
    }
    (loss, grad)
}

/// Masked L1 on depth: mean over pixels with a valid target (> 0) and a silhouette above
/// `min_alpha` of |D − t|, D the α-weighted rendered depth (Σ zᵢαᵢTᵢ, ≈ the expected depth where
/// the map is opaque). Returns the gradient with respect to D.
pub fn l1_depth(depth: &[f32], alpha: &[f32], target: &[f32], min_alpha: f32) -> (f64, Vec<f32>) {
    assert_eq!(depth.len(), target.len());
    assert_eq!(alpha.len(), target.len());
    let on = |i: usize| target[i] > 0.0 && target[i].is_finite() && alpha[i] >= min_alpha;
    let count = (0..depth.len()).filter(|&i| on(i)).count();
    let mut grad = vec![0.0f32; depth.len()];
    if count == 0 {
        return (0.0, grad);
    }
    let s = 1.0 / count as f64;
    let mut loss = 0.0;
    for i in 0..depth.len() {
        if on(i) {
            let d = f64::from(depth[i]) - f64::from(target[i]);
            loss += d.abs() * s;
            grad[i] = if d == 0.0 {
                0.0
            } else {
                (d.signum() * s) as f32
            };
        }
    }
    (loss, grad)
}

/// Masked L1 on the expected depth D/α: mean over pixels with a valid target (> 0) and a
/// silhouette of at least `min_alpha` of |D/α − t|, with the gradients with respect to the
/// α-weighted depth D and the silhouette α. Unlike [`l1_depth`], a partly transparent map cannot
/// lower it by trading α for depth (L1 on D pulls the surface behind the truth where α < 1,
/// and tracking against D/α then moves the camera back by the same amount).
pub fn l1_expected_depth(
    depth: &[f32],
    alpha: &[f32],
    target: &[f32],
    min_alpha: f32,
) -> (f64, Vec<f32>, Vec<f32>) {
    assert_eq!(depth.len(), target.len());
    assert_eq!(alpha.len(), target.len());
    let floor = min_alpha.max(1e-3);
    let on = |i: usize| target[i] > 0.0 && target[i].is_finite() && alpha[i] >= floor;
    let count = (0..depth.len()).filter(|&i| on(i)).count();
    let mut gd = vec![0.0f32; depth.len()];
    let mut ga = vec![0.0f32; depth.len()];
    if count == 0 {
        return (0.0, gd, ga);
    }
    let s = 1.0 / count as f64;
    let mut loss = 0.0;
    for i in 0..depth.len() {
        if on(i) {
            let a = f64::from(alpha[i]);
            let e = f64::from(depth[i]) / a;
            let r = e - f64::from(target[i]);
            loss += r.abs() * s;
            if r != 0.0 {
                let g = r.signum() * s;
                gd[i] = (g / a) as f32;
                ga[i] = (-g * e / a) as f32;
            }
        }
    }
    (loss, gd, ga)
}

/// The 11-tap Gaussian window (σ = 1.5) of SSIM, normalised.
pub fn ssim_window() -> [f64; 11] {
    let mut w = [0.0; 11];
    for (i, v) in w.iter_mut().enumerate() {
        let x = i as f64 - 5.0;
        *v = (-x * x / (2.0 * 1.5 * 1.5)).exp();
    }
    let s: f64 = w.iter().sum();
    w.map(|v| v / s)
}

/// Separable valid filtering with an 11-tap window: output (w − 10) × (h − 10), row-major.
/// `w` and `h` must be at least 11.
pub fn filter_valid(p: &[f64], w: usize, h: usize, k: &[f64; 11]) -> Vec<f64> {
    let (ow, oh) = (w - 10, h - 10);
    let mut tmp = vec![0.0; ow * h];
    for y in 0..h {
        for x in 0..ow {
            tmp[y * ow + x] = (0..11).map(|i| k[i] * p[y * w + x + i]).sum();
        }
    }
    let mut out = vec![0.0; ow * oh];
    for y in 0..oh {
        for x in 0..ow {
            out[y * ow + x] = (0..11).map(|i| k[i] * tmp[(y + i) * ow + x]).sum();
        }
    }
    out
}

/// The adjoint of [`filter_valid`]: scatters a (w − 10) × (h − 10) map back to w × h.
fn filter_valid_adjoint(q: &[f64], w: usize, h: usize, k: &[f64; 11]) -> Vec<f64> {
    let (ow, oh) = (w - 10, h - 10);
    let mut tmp = vec![0.0; ow * h];
    for y in 0..oh {
        for x in 0..ow {
            let v = q[y * ow + x];
            for i in 0..11 {
                tmp[(y + i) * ow + x] += k[i] * v;
            }
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..ow {
            let v = tmp[y * ow + x];
            for i in 0..11 {
                out[y * w + x + i] += k[i] * v;
            }
        }
    }
    out
}

/// SSIM loss 1 − SSIM (Wang et al. 2004: 11×11 Gaussian window σ 1.5, K1 0.01, K2 0.03, mean
/// over the positions where the window fits and over the channels) and its gradient with
/// respect to `render`. Images must be at least 11 × 11.
pub fn ssim(render: &[[f32; 3]], target: &[[f32; 3]], w: usize, h: usize) -> (f64, Vec<[f32; 3]>) {
    assert!(
        w >= 11 && h >= 11,
        "SSIM needs at least 11x11 pixels, got {w}x{h}"
    );
    assert_eq!(render.len(), w * h);
    assert_eq!(target.len(), w * h);
    let k = ssim_window();
    let (c1, c2) = (0.01f64 * 0.01, 0.03f64 * 0.03);
    let n_out = ((w - 10) * (h - 10)) as f64;
    let mut grad = vec![[0.0f32; 3]; w * h];
    let mut total = 0.0;
    for c in 0..3 {
        let x: Vec<f64> = render.iter().map(|p| f64::from(p[c])).collect();
        let y: Vec<f64> = target.iter().map(|p| f64::from(p[c])).collect();
        let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
        let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
        let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
        let mx = filter_valid(&x, w, h, &k);
        let my = filter_valid(&y, w, h, &k);
        let exx = filter_valid(&xx, w, h, &k);
        let eyy = filter_valid(&yy, w, h, &k);
        let exy = filter_valid(&xy, w, h, &k);
        // S = (A1 A2) / (B1 B2) with A1 = 2 μx μy + C1, A2 = 2 σxy + C2,
        // B1 = μx² + μy² + C1, B2 = σx² + σy² + C2, σx² = E[x²] − μx², σxy = E[xy] − μx μy.
        // dS/dμx, dS/dE[x²], dS/dE[xy] per output position, then the adjoint filter.
        let m = mx.len();
        let (mut d_mu, mut d_exx, mut d_exy) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
        for i in 0..m {
            let (ux, uy) = (mx[i], my[i]);
            let vx = exx[i] - ux * ux;
            let vy = eyy[i] - uy * uy;
            let cxy = exy[i] - ux * uy;
            let a1 = 2.0 * ux * uy + c1;
            let a2 = 2.0 * cxy + c2;
            let b1 = ux * ux + uy * uy + c1;
            let b2 = vx + vy + c2;
            let s = a1 * a2 / (b1 * b2);
            total += s;
            // Partial derivatives with σ's expressed through the raw moments.
            let ds_da1 = a2 / (b1 * b2);
            let ds_da2 = a1 / (b1 * b2);
            let ds_db1 = -s / b1;
            let ds_db2 = -s / b2;
            // a1: ∂/∂μx = 2 μy; a2: ∂/∂μx = −2 μy, ∂/∂E[xy] = 2; b1: ∂/∂μx = 2 μx;
            // b2: ∂/∂μx = −2 μx, ∂/∂E[x²] = 1.
            d_mu[i] =
                ds_da1 * 2.0 * uy + ds_da2 * (-2.0 * uy) + ds_db1 * 2.0 * ux + ds_db2 * (-2.0 * ux);
            d_exx[i] = ds_db2;
            d_exy[i] = ds_da2 * 2.0;
        }
        let g_mu = filter_valid_adjoint(&d_mu, w, h, &k);
        let g_xx = filter_valid_adjoint(&d_exx, w, h, &k);
        let g_xy = filter_valid_adjoint(&d_exy, w, h, &k);
        // Loss = 1 − mean S over positions and channels.
        let scale = -1.0 / (3.0 * n_out);
        for p in 0..w * h {
            grad[p][c] = (scale * (g_mu[p] + 2.0 * x[p] * g_xx[p] + y[p] * g_xy[p])) as f32;
        }
    }
    (1.0 - total / (3.0 * n_out), grad)
}

/// The SSIM map of [`ssim`] (mean over the channels), one value per pixel: the SSIM of the
/// window centred on it, the nearest window's at the 5-pixel border. Its mean over the interior
/// is 1 − the SSIM loss. Images must be at least 11 × 11.
pub fn ssim_map(render: &[[f32; 3]], target: &[[f32; 3]], w: usize, h: usize) -> Vec<f64> {
    assert!(
        w >= 11 && h >= 11,
        "SSIM needs at least 11x11 pixels, got {w}x{h}"
    );
    let k = ssim_window();
    let (c1, c2) = (0.01f64 * 0.01, 0.03f64 * 0.03);
    let (ow, oh) = (w - 10, h - 10);
    let mut valid = vec![0.0; ow * oh];
    for c in 0..3 {
        let x: Vec<f64> = render.iter().map(|p| f64::from(p[c])).collect();
        let y: Vec<f64> = target.iter().map(|p| f64::from(p[c])).collect();
        let prod =
            |a: &[f64], b: &[f64]| -> Vec<f64> { a.iter().zip(b).map(|(p, q)| p * q).collect() };
        let mx = filter_valid(&x, w, h, &k);
        let my = filter_valid(&y, w, h, &k);
        let exx = filter_valid(&prod(&x, &x), w, h, &k);
        let eyy = filter_valid(&prod(&y, &y), w, h, &k);
        let exy = filter_valid(&prod(&x, &y), w, h, &k);
        for i in 0..valid.len() {
            let (ux, uy) = (mx[i], my[i]);
            let a = (2.0 * ux * uy + c1) * (2.0 * (exy[i] - ux * uy) + c2);
            let b = (ux * ux + uy * uy + c1) * (exx[i] - ux * ux + eyy[i] - uy * uy + c2);
            valid[i] += a / b / 3.0;
        }
    }
    let mut out = vec![0.0; w * h];
    for v in 0..h {
        let y = v.clamp(5, h - 6) - 5;
        for u in 0..w {
            out[v * w + u] = valid[y * ow + u.clamp(5, w - 6) - 5];
        }
    }
    out
}

/// Settings of the frequency-domain depth loss.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrequencyLossParams {
    /// Patch side, pixels (patches tile the image; a partial border is left out).
    pub patch: usize,
    /// Weight of the phase term beside the magnitude term.
    pub phase_weight: f64,
    /// Exponent γ on the spectral complexity in the patch weight.
    pub complexity_power: f64,
}

impl Default for FrequencyLossParams {
    fn default() -> Self {
        Self {
            patch: 16,
            phase_weight: 0.5,
            complexity_power: 1.0,
        }
    }
}

/// The local frequency-domain perceptual loss on depth (after MipSLAM): the depth map is cut
/// into P × P patches, each patch (times a Hann window, its mean removed) goes through a 2D DFT,
/// and the loss compares the spectra of render and target:
///
/// L = Σ_patches w_p / Σ w_p · (1/K) Σ_k [ | |F_k| − |G_k| | + λ_φ |G_k| (1 − cos(φ_F,k − φ_G,k)) ] / s_p
///
/// over the non-DC bins k, where s_p = (1/K) Σ_k |G_k| + ε normalises each patch (so flat and
/// busy patches are on one scale) and w_p = H_p^γ is the spectral complexity of the target patch:
/// the normalised spectral entropy H_p = −Σ p_k ln p_k / ln K of p_k = |G_k|² / Σ|G|² (0 for a
/// single frequency, 1 for white). The weights depend on the target only. Pixels with an invalid
/// target (≤ 0) make the whole patch skip. Returns the gradient with respect to `depth`.
pub fn frequency_depth(
    depth: &[f32],
    target: &[f32],
    w: usize,
    h: usize,
    params: &FrequencyLossParams,
) -> (f64, Vec<f32>) {
    assert_eq!(depth.len(), w * h);
    assert_eq!(target.len(), w * h);
    let p = params.patch.max(2);
    let mut grad = vec![0.0f32; w * h];
    let (px, py) = (w / p, h / p);
    if px == 0 || py == 0 {
        return (0.0, grad);
    }
    let dft = PatchDft::new(p);
    let image = PatchImages { depth, target, w };
    let mut patches = Vec::new();
    for by in 0..py {
        for bx in 0..px {
            if let Some(q) = dft.spectra(&image, bx * p, by * p, params.complexity_power) {
                patches.push(q);
            }
        }
    }
    let wsum: f64 = patches.iter().map(|q| q.weight).sum();
    if patches.is_empty() || wsum <= 0.0 {
        return (0.0, grad);
    }
    let mut loss = 0.0;
    for q in &patches {
        dft.accumulate(q, wsum, params.phase_weight, w, &mut loss, &mut grad);
    }
    (loss, grad)
}

/// The depth and target images of [`frequency_depth`] (row-major, `w` wide).
struct PatchImages<'a> {
    depth: &'a [f32],
    target: &'a [f32],
    w: usize,
}

/// One patch of [`frequency_depth`]: its corner, complexity weight, normalisation and the
/// spectra of the render (`f`) and the target (`g`).
struct DepthPatch {
    x0: usize,
    y0: usize,
    weight: f64,
    norm: f64,
    f: Vec<Complex64>,
    g: Vec<Complex64>,
}

/// The P × P patch transforms of [`frequency_depth`]: forward and inverse plans and the Hann
/// window.
struct PatchDft {
    p: usize,
    fwd: std::sync::Arc<dyn rustfft::Fft<f64>>,
    inv: std::sync::Arc<dyn rustfft::Fft<f64>>,
    hann: Vec<f64>,
}

impl PatchDft {
    const EPS: f64 = 1e-6;

    fn new(p: usize) -> Self {
        let mut planner = FftPlanner::<f64>::new();
        let fwd = planner.plan_fft_forward(p);
        let inv = planner.plan_fft_inverse(p);
        let hann: Vec<f64> = (0..p)
            .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * (i as f64 + 0.5) / p as f64).cos())
            .collect();
        Self { p, fwd, inv, hann }
    }

    fn win(&self, i: usize, j: usize) -> f64 {
        self.hann[i] * self.hann[j]
    }

    /// Non-DC bins of a patch.
    fn k_bins(&self) -> f64 {
        (self.p * self.p - 1) as f64
    }

    /// 2D DFT of a p×p real patch (rows then columns), in place.
    fn dft2(&self, buf: &mut [Complex64], plan: &std::sync::Arc<dyn rustfft::Fft<f64>>) {
        let p = self.p;
        for r in 0..p {
            plan.process(&mut buf[r * p..(r + 1) * p]);
        }
        let mut col = vec![Complex64::new(0.0, 0.0); p];
        for c in 0..p {
            for r in 0..p {
                col[r] = buf[r * p + c];
            }
            plan.process(&mut col);
            for r in 0..p {
                buf[r * p + c] = col[r];
            }
        }
    }

    /// The spectra and weight of the patch with corner (x0, y0); None when a target pixel in it
    /// is invalid.
    fn spectra(
        &self,
        im: &PatchImages<'_>,
        x0: usize,
        y0: usize,
        complexity_power: f64,
    ) -> Option<DepthPatch> {
        let (p, w) = (self.p, im.w);
        let k_bins = self.k_bins();
        let mut src = vec![0.0; p * p];
        let mut tgt = vec![0.0; p * p];
        for j in 0..p {
            for i in 0..p {
                let t = im.target[(y0 + j) * w + x0 + i];
                if !(t > 0.0 && t.is_finite()) {
                    return None;
                }
                tgt[j * p + i] = f64::from(t);
                src[j * p + i] = f64::from(im.depth[(y0 + j) * w + x0 + i]);
            }
        }
        // Windowed, mean removed (the windowed mean, so that DC is exactly zero before the
        // window; DC is excluded from the loss anyway).
        let ms = src.iter().sum::<f64>() / (p * p) as f64;
        let mt = tgt.iter().sum::<f64>() / (p * p) as f64;
        let mut f: Vec<Complex64> = (0..p * p)
            .map(|q| Complex64::new((src[q] - ms) * self.win(q % p, q / p), 0.0))
            .collect();
        let mut g: Vec<Complex64> = (0..p * p)
            .map(|q| Complex64::new((tgt[q] - mt) * self.win(q % p, q / p), 0.0))
            .collect();
        self.dft2(&mut f, &self.fwd);
        self.dft2(&mut g, &self.fwd);
        let power: f64 = g.iter().skip(1).map(|z| z.norm_sqr()).sum();
        let entropy = if power > 0.0 {
            -g.iter()
                .skip(1)
                .map(|z| z.norm_sqr() / power)
                .filter(|q| *q > 0.0)
                .map(|q| q * q.ln())
                .sum::<f64>()
                / k_bins.ln()
        } else {
            0.0
        };
        let norm = g.iter().skip(1).map(|z| z.norm()).sum::<f64>() / k_bins + Self::EPS;
        Some(DepthPatch {
            x0,
            y0,
            weight: entropy.max(0.0).powf(complexity_power),
            norm,
            f,
            g,
        })
    }

    /// Adds patch `q`'s loss (total weight `wsum`) to `loss` and its gradient with respect to
    /// the depth to `grad` (`w` wide).
    fn accumulate(
        &self,
        q: &DepthPatch,
        wsum: f64,
        phase_weight: f64,
        w: usize,
        loss: &mut f64,
        grad: &mut [f32],
    ) {
        let p = self.p;
        let scale = q.weight / wsum / self.k_bins() / q.norm;
        // Gradient with respect to F (g = ∂L/∂Re F + i ∂L/∂Im F), DC bin excluded.
        let mut gf = vec![Complex64::new(0.0, 0.0); p * p];
        for b in 1..p * p {
            let (fz, gz) = (q.f[b], q.g[b]);
            let (fm, gm) = (fz.norm(), gz.norm());
            *loss += scale * (fm - gm).abs();
            if fm > 1e-12 {
                gf[b] += fz / fm * (scale * (fm - gm).signum() * f64::from(fm != gm));
            }
            if fm > 1e-12 && gm > 1e-12 {
                let u = fz / fm;
                let v = gz / gm;
                let cosd = (u * v.conj()).re;
                let lw = scale * phase_weight * gm;
                *loss += lw * (1.0 - cosd);
                // ∂cos/∂F = (v − cos · u) / |F|.
                gf[b] -= (v - u * cosd) * (lw / fm);
            }
        }
        // ∂L/∂x = Re(Wᴴ g) for F = W x: the unnormalised inverse DFT.
        self.dft2(&mut gf, &self.inv);
        // Through the window and the mean removal: x̃_q = (x_q − mean(x)) win_q.
        let mut gx = vec![0.0; p * p];
        let mut mean_term = 0.0;
        for r in 0..p * p {
            let gw = gf[r].re * self.win(r % p, r / p);
            gx[r] = gw;
            mean_term += gw;
        }
        mean_term /= (p * p) as f64;
        for j in 0..p {
            for i in 0..p {
                grad[(q.y0 + j) * w + q.x0 + i] += (gx[j * p + i] - mean_term) as f32;
            }
        }
    }
}
