//! The LSTM recurrence as one candle custom op with its own backward pass (backpropagation
//! through time written out): candle's autograd over per-step `narrow`s of the gate vector
//! allocates a zero-padded copy of the whole tensor for every slice, which dominated the step.
//!
//! The op takes the input projections of every step, `xw` = x·W_ihᵀ, time-major ((T·B) × 4H,
//! gate order i, f, g, o as in torch), W_hh (4H × H) and the bias b_ih + b_hh (4H), and returns
//! the hidden states of every step ((T·B) × H), starting from zero state. Its backward returns
//! the gradients of `xw` (from which autograd finishes W_ih and the input), of W_hh and of the
//! bias (the row sums of the gate gradients: candle's broadcast-add backward is a strided
//! reduction over the whole gate tensor).

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Device, Layout, Shape, Tensor};

/// e^x for f32 in plain arithmetic (Cephes' `expf`: x = n·ln2 + r, |r| ≤ ln2/2, a degree-6
/// polynomial for e^r; relative error ≈ 2e-7), written without calls or branches so that the
/// loops over a layer's gates are vectorized (libm's `expf` is a call per element).
#[inline(always)]
pub(crate) fn exp_f32(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2^23: adding it rounds to an integer
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E + MAGIC) - MAGIC;
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5;
    let e = p * r * r + r + 1.0;
    e * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// Logistic function.
#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp_f32(-x))
}

/// tanh(x) = 2·σ(2x) − 1.
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    2.0 / (1.0 + exp_f32(-2.0 * x)) - 1.0
}

/// The activated gates of one step for one row: `pre` (4H) in, `gates` (4H: i, f, g, o
/// activated), the new cell `c` (H, updated in place from the previous cell), `tc` = tanh(c)
/// and the hidden state `h` (H) out.
#[inline]
pub(crate) fn cell(pre: &[f32], gates: &mut [f32], c: &mut [f32], tc: &mut [f32], h: &mut [f32]) {
    let n = h.len();
    for j in 0..n {
        let i = sigmoid(pre[j]);
        let f = sigmoid(pre[n + j]);
        let g = tanh(pre[2 * n + j]);
        let o = sigmoid(pre[3 * n + j]);
        let cn = f * c[j] + i * g;
        let t = tanh(cn);
        gates[j] = i;
        gates[n + j] = f;
        gates[2 * n + j] = g;
        gates[3 * n + j] = o;
        c[j] = cn;
        tc[j] = t;
        h[j] = o * t;
    }
}

struct Cache {
    /// Activated gates, (T·B) × 4H.
    gates: Vec<f32>,
    /// Cells, (T·B) × H.
    c: Vec<f32>,
    /// tanh of the cells, (T·B) × H.
    tc: Vec<f32>,
}

/// The recurrence over `t` steps of `b` rows with hidden size `h`.
pub(crate) struct LstmSeq {
    pub t: usize,
    pub b: usize,
    pub h: usize,
    cache: Mutex<Option<Cache>>,
}

impl LstmSeq {
    pub(crate) fn new(t: usize, b: usize, h: usize) -> LstmSeq {
        LstmSeq {
            t,
            b,
            h,
            cache: Mutex::new(None),
        }
    }
}

fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> candle_core::Result<&'a [f32]> {
    let v = s.as_slice::<f32>()?;
    let (a, b) = l
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("lstm: {what} is not contiguous")))?;
    Ok(&v[a..b])
}

impl CustomOp3 for LstmSeq {
    fn name(&self) -> &'static str {
        "lstm-seq"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (t_len, b, h) = (self.t, self.b, self.h);
        let xw = slice(s1, l1, "xw")?;
        let w = slice(s2, l2, "w_hh")?;
        let bias = slice(s3, l3, "bias")?;
        if xw.len() != t_len * b * 4 * h || w.len() != 4 * h * h || bias.len() != 4 * h {
            return Err(candle_core::Error::Msg(format!(
                "lstm: xw has {} values, w_hh {}, bias {} (T {t_len}, B {b}, H {h})",
                xw.len(),
                w.len(),
                bias.len()
            )));
        }
        let dev = Device::Cpu;
        // W_hhᵀ as a transposed view (gemm packs it either way).
        let wt = Tensor::from_slice(w, (4 * h, h), &dev)?.t()?;
        let mut gates = vec![0.0f32; t_len * b * 4 * h];
        let mut c = vec![0.0f32; t_len * b * h];
        let mut tc = vec![0.0f32; t_len * b * h];
        let mut hs = vec![0.0f32; t_len * b * h];
        let mut c_prev = vec![0.0f32; b * h];
        for t in 0..t_len {
            let x_t = &xw[t * b * 4 * h..(t + 1) * b * 4 * h];
            let mut pre: Vec<f32> = if t == 0 {
                x_t.to_vec()
            } else {
                let hp = Tensor::from_slice(&hs[(t - 1) * b * h..t * b * h], (b, h), &dev)?;
                let mut r = hp.matmul(&wt)?.flatten_all()?.to_vec1::<f32>()?;
                for (r, x) in r.iter_mut().zip(x_t) {
                    *r += x;
                }
                r
            };
            for row in pre.chunks_exact_mut(4 * h) {
                for (p, b) in row.iter_mut().zip(bias) {
                    *p += b;
                }
            }
            for row in 0..b {
                let o4 = (t * b + row) * 4 * h;
                let o1 = (t * b + row) * h;
                let cp = &mut c_prev[row * h..(row + 1) * h];
                cell(
                    &pre[row * 4 * h..(row + 1) * 4 * h],
                    &mut gates[o4..o4 + 4 * h],
                    cp,
                    &mut tc[o1..o1 + h],
                    &mut hs[o1..o1 + h],
                );
                c[o1..o1 + h].copy_from_slice(cp);
            }
        }
        *self.cache.lock().unwrap_or_else(|e| e.into_inner()) = Some(Cache { gates, c, tc });
        Ok((CpuStorage::F32(hs), Shape::from((t_len * b, h))))
    }

    fn bwd(
        &self,
        _xw: &Tensor,
        w_hh: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        with_f32(res, |hs| {
            with_f32(grad_res, |gy| self.backward(w_hh, hs, gy))
        })??
    }
}

/// Runs `f` on the values of `t`: borrowed when contiguous on the CPU, else copied.
fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    {
        let (st, l) = t.storage_and_layout();
        if let (candle_core::Storage::Cpu(cpu), Some((a, b))) = (&*st, l.contiguous_offsets()) {
            return Ok(f(&cpu.as_slice::<f32>()?[a..b]));
        }
    }
    Ok(f(&t.flatten_all()?.to_vec1::<f32>()?))
}

impl LstmSeq {
    /// Backpropagation through time from the hidden states `hs` and their gradient `gy`.
    fn backward(
        &self,
        w_hh: &Tensor,
        hs: &[f32],
        gy: &[f32],
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (t_len, b, h) = (self.t, self.b, self.h);
        let cache = self
            .cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take()
            .ok_or_else(|| candle_core::Error::Msg("lstm: backward without forward".into()))?;
        let w = w_hh.detach();
        let dev = Device::Cpu;
        let mut dg = vec![0.0f32; t_len * b * 4 * h];
        let mut dh_next = vec![0.0f32; b * h];
        let mut dc_next = vec![0.0f32; b * h];
        for t in (0..t_len).rev() {
            for row in 0..b {
                let o4 = (t * b + row) * 4 * h;
                let o1 = (t * b + row) * h;
                let g = &cache.gates[o4..o4 + 4 * h];
                let d = &mut dg[o4..o4 + 4 * h];
                for j in 0..h {
                    let (i, f, gg, o) = (g[j], g[h + j], g[2 * h + j], g[3 * h + j]);
                    let tcj = cache.tc[o1 + j];
                    let dh = gy[o1 + j] + dh_next[row * h + j];
                    let dc = dh * o * (1.0 - tcj * tcj) + dc_next[row * h + j];
                    let cp = if t == 0 { 0.0 } else { cache.c[o1 - b * h + j] };
                    d[j] = dc * gg * i * (1.0 - i);
                    d[h + j] = dc * cp * f * (1.0 - f);
                    d[2 * h + j] = dc * i * (1.0 - gg * gg);
                    d[3 * h + j] = dh * tcj * o * (1.0 - o);
                    dc_next[row * h + j] = dc * f;
                }
            }
            if t > 0 {
                let d_t =
                    Tensor::from_slice(&dg[t * b * 4 * h..(t + 1) * b * 4 * h], (b, 4 * h), &dev)?;
                dh_next = d_t.matmul(&w)?.flatten_all()?.to_vec1::<f32>()?;
            }
        }
        // dW_hh = Σ_{t ≥ 1} dG_tᵀ · h_{t−1}: one product over all steps.
        let dw = if t_len > 1 {
            let dgs = Tensor::from_slice(&dg[b * 4 * h..], ((t_len - 1) * b, 4 * h), &dev)?;
            let hp = Tensor::from_slice(&hs[..(t_len - 1) * b * h], ((t_len - 1) * b, h), &dev)?;
            dgs.t()?.matmul(&hp)?
        } else {
            Tensor::zeros((4 * h, h), candle_core::DType::F32, &dev)?
        };
        let mut db = vec![0.0f32; 4 * h];
        for row in dg.chunks_exact(4 * h) {
            for (s, d) in db.iter_mut().zip(row) {
                *s += d;
            }
        }
        let db = Tensor::from_vec(db, 4 * h, &dev)?;
        let dxw = Tensor::from_vec(dg, (t_len * b, 4 * h), &dev)?;
        Ok((Some(dxw), Some(dw), Some(db)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_sigmoid_tanh_are_accurate() {
        let mut worst = (0.0f64, 0.0f64, 0.0f64);
        for i in -20_000..=20_000 {
            let x = i as f32 * 0.004; // −80 … 80
            let e = f64::from(x).exp();
            worst.0 = worst.0.max((f64::from(exp_f32(x)) - e).abs() / e);
            let s = 1.0 / (1.0 + (-f64::from(x)).exp());
            worst.1 = worst.1.max((f64::from(sigmoid(x)) - s).abs());
            worst.2 = worst
                .2
                .max((f64::from(tanh(x)) - f64::from(x).tanh()).abs());
        }
        assert!(worst.0 < 5e-7, "exp relative error {}", worst.0);
        assert!(worst.1 < 2e-7 && worst.2 < 5e-7, "{worst:?}");
        assert_eq!(exp_f32(-1000.0), exp_f32(-87.0));
        assert!(exp_f32(1000.0).is_finite());
    }
}
