//! The matrix products of SAC's hand-written passes ([`super::grad`]), with the rounding of
//! their inputs that `matmul_precision = "medium-emulated"` asks for.
//!
//! Why emulate: whether bfloat16 products learn as well as float32 is a question about
//! numerics, not about hardware, but only CPUs with AMX-BF16 or AVX512-BF16 run `medium` in
//! bfloat16 (elsewhere oneDNN keeps float32, so the parity plan's two cells would be one
//! experiment). Emulated, every product gets the inputs AMX would see on any CPU: each input
//! rounded to bfloat16 (round to nearest even, as oneDNN's `fpmath_mode::bf16` converts), the
//! product of those exactly representable values summed in float32, the bias added in float32.
//! What differs from the real path is only the order of the float32 sums.
//!
//! Which products oneDNN takes to bfloat16 under `medium` (PyTorch's `use_mkldnn_bf32_matmul`,
//! libtorch 2.x): a 2-D product `[m, k] x [k, n]` only when `m * k * n > 16^3`; smaller ones stay
//! float32. [`Products::BF16_MIN_WORK`] is that threshold, so the emulation rounds the same
//! products (in SAC all but the output layers' bias gradients, `[1, B] x [B, 1]` and
//! `[1, B] x [B, 4]`).

use tch::{Kind, Tensor};

use crate::config::MatmulPrecision;

/// How the products treat their float32 inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Products {
    /// As libtorch computes them under the process's `matmul_precision`.
    #[default]
    AsConfigured,
    /// Inputs of every product above [`Products::BF16_MIN_WORK`] rounded to bfloat16 first
    /// (`matmul_precision = "medium-emulated"`); the product itself in float32.
    Bf16Inputs,
}

impl Products {
    /// Products with `m * k * n` at or below this stay float32 under oneDNN's bfloat16 mode.
    pub const BF16_MIN_WORK: i64 = 16 * 16 * 16;

    /// What `precision` asks of the hand-written products.
    pub fn of(precision: MatmulPrecision) -> Self {
        match precision {
            MatmulPrecision::MediumEmulated => Self::Bf16Inputs,
            _ => Self::AsConfigured,
        }
    }

    /// `a b` for `a` `[m, k]` and `b` `[k, n]`.
    pub fn mm(self, a: &Tensor, b: &Tensor) -> Tensor {
        match self.rounded(a, b) {
            Some((a, b)) => a.mm(&b),
            None => a.mm(b),
        }
    }

    /// `bias + a b`, `bias` broadcast over rows and added in float32.
    pub fn addmm(self, bias: &Tensor, a: &Tensor, b: &Tensor) -> Tensor {
        match self.rounded(a, b) {
            Some((a, b)) => bias.addmm(&a, &b),
            None => bias.addmm(a, b),
        }
    }

    /// `out = a b`, written into `out` (a view into a flat gradient, say).
    pub fn mm_out(self, out: &Tensor, a: &Tensor, b: &Tensor) {
        let _ = match self.rounded(a, b) {
            Some((a, b)) => a.mm_out(out, &b),
            None => a.mm_out(out, b),
        };
    }

    /// `acc += a b`, the sum in float32.
    pub fn add_mm_to(self, acc: &mut Tensor, a: &Tensor, b: &Tensor) {
        let _ = match self.rounded(a, b) {
            Some((a, b)) => acc.addmm_(&a, &b),
            None => acc.addmm_(a, b),
        };
    }

    /// Both inputs rounded to bfloat16 (as float32 tensors) when this product is emulated.
    fn rounded(self, a: &Tensor, b: &Tensor) -> Option<(Tensor, Tensor)> {
        let (m, k) = (a.size()[0], a.size()[1]);
        let n = b.size()[1];
        (self == Self::Bf16Inputs && m * k * n > Self::BF16_MIN_WORK)
            .then(|| (round_to_bf16(a), round_to_bf16(b)))
    }
}

/// `t`'s values rounded to the nearest bfloat16 (ties to even), kept as float32.
pub fn round_to_bf16(t: &Tensor) -> Tensor {
    t.to_kind(Kind::BFloat16).to_kind(Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// bfloat16 rounding written out on the bits: keep the top 16, round to nearest, ties to
    /// the even one (the independent reference for libtorch's conversion).
    fn bf16_by_bits(x: f32) -> f32 {
        let bits = x.to_bits();
        let lsb = (bits >> 16) & 1;
        f32::from_bits((bits.wrapping_add(0x7fff + lsb)) & 0xffff_0000)
    }

    fn naive_product(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    fn values(len: usize, seed: u32) -> Vec<f32> {
        // Values with full 24-bit mantissas, so rounding changes almost all of them.
        (0..len)
            .map(|i| {
                let h = (i as u32 ^ seed)
                    .wrapping_mul(2_654_435_761)
                    .rotate_left(13);
                (h as f32 / u32::MAX as f32 - 0.5) * 3.0
            })
            .collect()
    }

    fn tensor(v: &[f32], rows: i64, cols: i64) -> Tensor {
        Tensor::from_slice(v).view([rows, cols])
    }

    fn to_vec(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.contiguous().view([-1])).unwrap()
    }

    #[test]
    fn rounding_matches_the_bitwise_reference_ties_included() {
        let mut xs = values(4096, 7);
        // Exact ties: halfway between two bfloat16 values, with even and odd lower neighbours.
        xs.extend([
            f32::from_bits(0x3f80_8000),
            f32::from_bits(0x3f81_8000),
            -1.0,
            0.0,
        ]);
        let got = to_vec(&round_to_bf16(&Tensor::from_slice(&xs)));
        for (x, g) in xs.iter().zip(&got) {
            assert_eq!(g.to_bits(), bf16_by_bits(*x).to_bits(), "x = {x:e}");
        }
        assert_eq!(bf16_by_bits(f32::from_bits(0x3f80_8000)), 1.0); // tie to the even 1.0
        assert_eq!(
            bf16_by_bits(f32::from_bits(0x3f81_8000)).to_bits(),
            0x3f82_0000
        );
    }

    #[test]
    fn an_emulated_product_is_the_product_of_the_rounded_inputs() {
        let (m, k, n) = (32usize, 48usize, 24usize);
        let (a, b) = (values(m * k, 1), values(k * n, 2));
        let round = |v: &[f32]| v.iter().map(|x| bf16_by_bits(*x)).collect::<Vec<_>>();
        let want = naive_product(&round(&a), &round(&b), m, k, n);
        let exact = naive_product(&a, &b, m, k, n);
        let (ta, tb) = (
            tensor(&a, m as i64, k as i64),
            tensor(&b, k as i64, n as i64),
        );
        let got = to_vec(&Products::Bf16Inputs.mm(&ta, &tb));
        let float32 = to_vec(&Products::AsConfigured.mm(&ta, &tb));
        let max_diff = |x: &[f32], y: &[f32]| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max)
        };
        // Against the rounded inputs' product: float32 summation order only.
        assert!(max_diff(&got, &want) < 1e-4, "{}", max_diff(&got, &want));
        // Against the unrounded product: bfloat16's 2^-9 relative error per input shows.
        let off = max_diff(&got, &exact);
        assert!(off > 1e-3 && off < 0.5, "emulated product off by {off}");
        assert!(max_diff(&float32, &exact) < 1e-4);
    }

    #[test]
    fn every_entry_point_rounds_and_small_products_stay_float32() {
        let p = Products::Bf16Inputs;
        let (a, b) = (
            tensor(&values(64 * 64, 3), 64, 64),
            tensor(&values(64 * 64, 4), 64, 64),
        );
        let want = round_to_bf16(&a).mm(&round_to_bf16(&b));
        let bias = Tensor::from_slice(&values(64, 5));
        let close = |x: &Tensor, y: &Tensor| (x - y).abs().max().double_value(&[]) < 1e-4;
        assert!(close(&p.mm(&a, &b), &want));
        assert!(close(&p.addmm(&bias, &a, &b), &(&want + &bias)));
        let out = Tensor::zeros([64, 64], (Kind::Float, tch::Device::Cpu));
        p.mm_out(&out, &a, &b);
        assert!(close(&out, &want));
        let mut acc = bias.view([1, 64]).repeat([64, 1]);
        p.add_mm_to(&mut acc, &a, &b);
        assert!(close(&acc, &(&want + &bias)));
        // 1 x 64 x 64 = 4096 is not above the threshold: as float32.
        let row = a.narrow(0, 0, 1);
        assert!(close(&p.mm(&row, &b), &row.mm(&b)));
        assert!(!close(
            &p.mm(&row, &b),
            &round_to_bf16(&row).mm(&round_to_bf16(&b))
        ));
        assert_eq!(Products::default(), Products::AsConfigured);
    }
}
