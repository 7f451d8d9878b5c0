//! Two cells compared over their seeds: is one better, or are they the same within a margin?
//!
//! A plan's `[[comparison]]` names a reference cell and the cells to hold against it. For each
//! measure (final success, mean success over the evaluation marks) the report gives the
//! difference `cell - reference` with its standard error, a 95 % interval and a two-sided p
//! from Student's t. Seeds both cells finished are compared **paired** (the difference per
//! seed: the seed sets both cells' initial networks and training goals, so much of the spread
//! between seeds cancels, as it did in the parity plan; the runs are not deterministic, the
//! actors and the learner interleave by wall clock); with fewer than two
//! common seeds, Welch's unequal-variance test over all of each cell's seeds.
//!
//! With a margin `m` the question turns around, as it must for "does bfloat16 learn as well":
//! a non-significant difference is no evidence of sameness (few seeds make every difference
//! non-significant). Equivalence is shown by two one-sided tests at 5 % (Schuirmann's TOST),
//! which is the 90 % interval lying inside `(-m, +m)`.

use super::stats::{MeanSe, mean_se};

/// A difference of means and what is known of its spread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Difference {
    /// `cell - reference`, in the measure's units.
    pub mean: f64,
    /// Standard error of `mean`: of the per-seed differences' mean when paired, else
    /// `sqrt(se_ref² + se_cell²)` (Welch). 0 when every seed gave the same value.
    pub se: f64,
    /// Degrees of freedom of the t statistic (Welch-Satterthwaite when unpaired).
    pub df: f64,
    /// Seeds that entered: `(reference, cell)`; paired tests count the common seeds in both.
    pub n: (usize, usize),
    /// Whether the test was paired over common seeds (at least two of them), rather than
    /// Welch's over each cell's seeds.
    pub paired: bool,
}

impl Difference {
    /// The two-sided interval at `confidence` (0.95 for 95 %).
    pub fn interval(&self, confidence: f64) -> (f64, f64) {
        let half = if self.se > 0.0 {
            t_quantile(0.5 + confidence / 2.0, self.df) * self.se
        } else {
            0.0
        };
        (self.mean - half, self.mean + half)
    }

    /// The two-sided p of "no difference".
    pub fn p_value(&self) -> f64 {
        if self.se > 0.0 {
            2.0 * (1.0 - t_cdf((self.mean / self.se).abs(), self.df))
        } else if self.mean == 0.0 {
            1.0
        } else {
            0.0
        }
    }
}

/// The difference `cell - reference` of per-seed values `(seed, value)`: paired over the common
/// seeds when there are at least two, else Welch's test; `None` when neither has enough seeds.
pub fn difference(reference: &[(u64, f64)], cell: &[(u64, f64)]) -> Option<Difference> {
    let pairs: Vec<f64> = cell
        .iter()
        .filter_map(|&(seed, v)| {
            reference
                .iter()
                .find(|&&(s, _)| s == seed)
                .map(|&(_, r)| v - r)
        })
        .collect();
    if let Some(MeanSe {
        mean,
        se: Some(se),
        n: k,
    }) = mean_se(&pairs)
    {
        return Some(Difference {
            mean,
            se,
            df: (k - 1) as f64,
            n: (k, k),
            paired: true,
        });
    }
    let values = |xs: &[(u64, f64)]| xs.iter().map(|&(_, v)| v).collect::<Vec<_>>();
    let (
        MeanSe {
            mean: ma,
            se: Some(sa),
            n: na,
        },
        MeanSe {
            mean: mb,
            se: Some(sb),
            n: nb,
        },
    ) = (mean_se(&values(reference))?, mean_se(&values(cell))?)
    else {
        return None;
    };
    // Welch: each side's squared standard error, var / n.
    let (wa, wb) = (sa * sa, sb * sb);
    let se = (wa + wb).sqrt();
    let df = if wa + wb > 0.0 {
        (wa + wb).powi(2) / (wa * wa / (na - 1) as f64 + wb * wb / (nb - 1) as f64)
    } else {
        (na + nb - 2) as f64
    };
    Some(Difference {
        mean: mb - ma,
        se,
        df,
        n: (na, nb),
        paired: false,
    })
}

/// What a comparison concludes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// The 95 % interval lies above 0.
    Higher,
    /// The 95 % interval lies below 0.
    Lower,
    /// The 90 % interval lies inside the margin (both one-sided tests reject at 5 %).
    Equivalent {
        /// The margin `m` of `(-m, +m)`, in the difference's units.
        margin: f64,
    },
    /// Neither a difference nor, where a margin was given, equivalence.
    Undecided,
}

/// The verdict on `d`, with an equivalence `margin` (same units) or without one.
pub fn verdict(d: &Difference, margin: Option<f64>) -> Verdict {
    if let Some(m) = margin {
        let (lo, hi) = d.interval(0.90);
        if -m < lo && hi < m {
            return Verdict::Equivalent { margin: m };
        }
    }
    let (lo, hi) = d.interval(0.95);
    if lo > 0.0 {
        Verdict::Higher
    } else if hi < 0.0 {
        Verdict::Lower
    } else {
        Verdict::Undecided
    }
}

/// Student's t distribution function with `df` degrees of freedom (`df >= 1`, not necessarily
/// whole: Welch's are not).
pub fn t_cdf(t: f64, df: f64) -> f64 {
    let tail = 0.5 * regularized_incomplete_beta(df / (df + t * t), df / 2.0, 0.5);
    if t >= 0.0 { 1.0 - tail } else { tail }
}

/// The `p` quantile of Student's t with `df` degrees of freedom, by bisection on [`t_cdf`].
pub fn t_quantile(p: f64, df: f64) -> f64 {
    if p < 0.5 {
        return -t_quantile(1.0 - p, df);
    }
    let mut hi = 1.0;
    while t_cdf(hi, df) < p && hi < 1e12 {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if t_cdf(mid, df) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 * hi.max(1.0) {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// `I_x(a, b)`, by its continued fraction (modified Lentz), on the side where it converges fast.
fn regularized_incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_fraction(x, a, b) / a
    } else {
        1.0 - front * beta_fraction(1.0 - x, b, a) / b
    }
}

fn beta_fraction(x: f64, a: f64, b: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let guard = |v: f64| if v.abs() < TINY { TINY } else { v };
    let mut c = 1.0;
    let mut d = 1.0 / guard(1.0 - (a + b) * x / (a + 1.0));
    let mut h = d;
    for m in 1..=500 {
        let m = m as f64;
        // The even and the odd term of the fraction.
        let even = m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m));
        d = 1.0 / guard(1.0 + even * d);
        c = guard(1.0 + even / c);
        h *= d * c;
        let odd = -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0));
        d = 1.0 / guard(1.0 + odd * d);
        c = guard(1.0 + odd / c);
        let step = d * c;
        h *= step;
        if (step - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// `ln Γ(x)` for `x >= 0.5`, Lanczos' approximation (g = 7, 9 terms; relative error ~1e-15).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    let x = x - 1.0;
    let series = C[0]
        + C[1..]
            .iter()
            .enumerate()
            .map(|(i, c)| c / (x + i as f64 + 1.0))
            .sum::<f64>();
    let t = x + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + series.ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn the_t_distribution_matches_its_closed_forms_and_the_tables() {
        // df = 1 is Cauchy, df = 2 has a closed form too.
        for t in [-30.0, -2.0, -0.3, 0.0, 0.7, 1.0, 4.0, 100.0] {
            let cauchy = 0.5 + f64::atan(t) / std::f64::consts::PI;
            assert!(close(t_cdf(t, 1.0), cauchy, 1e-12), "df 1, t {t}");
            let two = 0.5 + t / (2.0 * (2.0 + t * t).sqrt());
            assert!(close(t_cdf(t, 2.0), two, 1e-12), "df 2, t {t}");
        }
        // Two-sided 95 % and 90 % critical values, as printed in every table.
        for (p, df, table) in [
            (0.975, 1.0, 12.706),
            (0.975, 2.0, 4.303),
            (0.975, 5.0, 2.571),
            (0.975, 8.0, 2.306),
            (0.975, 30.0, 2.042),
            (0.95, 5.0, 2.015),
            (0.95, 10.0, 1.812),
            (0.95, 1e7, 1.645),
            (0.975, 1e7, 1.960),
        ] {
            let q = t_quantile(p, df);
            assert!(close(q, table, 5e-4), "t({p}, {df}) = {q}, table {table}");
            assert!(close(t_cdf(q, df), p, 1e-10));
            assert!(close(t_quantile(1.0 - p, df), -q, 1e-9));
        }
        // Whole-number tables say nothing of Welch's fractional df: SciPy 1.x's values.
        assert!(close(t_cdf(2.1, 3.7), 0.945_367_647_458_887_7, 1e-12));
        assert!(close(t_cdf(-0.4, 7.25), 0.350_340_362_781_039_4, 1e-12));
        assert!(close(t_quantile(0.95, 4.6), 2.054_407_530_709_113, 1e-9));
        // ln Γ at whole and half numbers: (n-1)! and sqrt(pi).
        assert!(close(ln_gamma(5.0), 24f64.ln(), 1e-12));
        assert!(close(
            ln_gamma(0.5),
            std::f64::consts::PI.sqrt().ln(),
            1e-12
        ));
    }

    #[test]
    fn common_seeds_pair_and_the_rest_compare_by_welch() {
        // Seed effects of +-20 that both cells share, and a steady +3 between them: paired,
        // the difference is exactly 3 with no spread.
        let reference = [(1, 50.0), (2, 70.0), (3, 30.0)];
        let cell = [(1, 53.0), (2, 73.0), (3, 33.0)];
        let d = difference(&reference, &cell).unwrap();
        assert!(d.paired && d.n == (3, 3) && d.df == 2.0);
        assert!(close(d.mean, 3.0, 1e-12) && close(d.se, 0.0, 1e-12));
        assert_eq!(d.p_value(), 0.0);
        assert_eq!(verdict(&d, None), Verdict::Higher);

        // Disjoint seeds: Welch. Equal sizes and variances give df = 2 (n - 1) and
        // se = sqrt(2 s^2 / n): here s^2 = 400 on both sides, n = 3.
        let other = [(4, 53.0), (5, 73.0), (6, 33.0)];
        let d = difference(&reference, &other).unwrap();
        assert!(!d.paired && d.n == (3, 3));
        assert!(close(d.mean, 3.0, 1e-12));
        assert!(close(d.se, (2.0f64 * 400.0 / 3.0).sqrt(), 1e-12));
        assert!(close(d.df, 4.0, 1e-12));
        let (lo, hi) = d.interval(0.95);
        assert!(
            close(hi - 3.0, 2.776 * d.se, 2e-3 * d.se),
            "t(0.975, 4) = 2.776"
        );
        assert!(close(3.0 - lo, hi - 3.0, 1e-9));
        assert_eq!(verdict(&d, None), Verdict::Undecided);

        // Welch-Satterthwaite with unequal variances, by hand: variances 500/3 (n = 4) and
        // 2 (n = 2), so the squared standard errors are 500/12 and 1.
        let a = [(1, 0.0), (2, 10.0), (3, 20.0), (4, 30.0)];
        let b = [(7, 1.0), (8, 3.0)];
        let d = difference(&a, &b).unwrap();
        let (wa, wb) = (500.0 / 3.0 / 4.0, 2.0 / 2.0);
        let df = (wa + wb) * (wa + wb) / (wa * wa / 3.0 + wb * wb / 1.0);
        assert!(close(d.df, df, 1e-9) && close(d.se, (wa + wb).sqrt(), 1e-12));
        assert!(close(d.mean, 2.0 - 15.0, 1e-12));
        // SciPy's `ttest_ind(equal_var=False)` on the same numbers: df 3.1403, p 0.13655.
        assert!(close(d.df, 3.140_301_558_906_210_7, 1e-9));
        assert!(close(d.p_value(), 0.136_551_422_315_067_92, 1e-9));

        // One seed on a side and no two in common: nothing to say.
        assert!(difference(&[(1, 1.0)], &other).is_none());
    }

    #[test]
    fn a_margin_asks_for_equivalence_and_few_seeds_cannot_give_it() {
        // A small, tight difference is equivalent within 5 but not within 1.
        let d = Difference {
            mean: 0.5,
            se: 0.5,
            df: 8.0,
            n: (9, 9),
            paired: true,
        };
        assert_eq!(verdict(&d, Some(5.0)), Verdict::Equivalent { margin: 5.0 });
        assert_eq!(verdict(&d, Some(1.0)), Verdict::Undecided);
        assert_eq!(verdict(&d, None), Verdict::Undecided);
        // The same difference with a wide interval: neither shown.
        let wide = Difference { se: 4.0, ..d };
        assert_eq!(verdict(&wide, Some(5.0)), Verdict::Undecided);
        // Equivalent within a wide margin and yet different from zero: equivalence is the
        // question a margin asks.
        let tight = Difference {
            mean: 2.0,
            se: 0.2,
            ..d
        };
        assert_eq!(verdict(&tight, None), Verdict::Higher);
        assert_eq!(
            verdict(&tight, Some(5.0)),
            Verdict::Equivalent { margin: 5.0 }
        );
        let below = Difference {
            mean: -2.0,
            ..tight
        };
        assert_eq!(verdict(&below, None), Verdict::Lower);
        assert!(below.p_value() < 1e-5 && wide.p_value() > 0.5);
    }
}
