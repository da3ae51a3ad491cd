//! Statistics over training seeds: the mean with its 95 % Student t confidence interval, Welch's
//! unequal-variance t test and an exact permutation test of the difference of means. The t
//! distribution is evaluated through the regularized incomplete beta function
//! (`P(|T| > t) = I_{df / (df + t^2)}(df / 2, 1 / 2)`), computed by its continued fraction.

use serde::Serialize;

/// A p value in text: three decimals, or two significant digits below 0.001.
pub(crate) fn p_text(p: f64) -> String {
    if p < 1e-3 {
        format!("{p:.1e}")
    } else {
        format!("{p:.3}")
    }
}

/// Mean of a non-empty slice.
pub(crate) fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Sample variance (n - 1 in the denominator) of at least two values.
fn variance(v: &[f64]) -> f64 {
    let m = mean(v);
    v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64
}

/// A mean over `n` values and, from two values on, its 95 % confidence interval
/// `mean +- t_{0.975, n-1} s / sqrt(n)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub(crate) struct Estimate {
    /// Number of values (training seeds).
    pub(crate) n: usize,
    /// Their mean.
    pub(crate) mean: f64,
    /// Sample standard deviation; `None` for one value.
    pub(crate) sd: Option<f64>,
    /// Lower and upper end of the 95 % interval; `None` for one value.
    pub(crate) ci95: Option<(f64, f64)>,
}

impl Estimate {
    /// The estimate from `values` (non-empty).
    pub(crate) fn of(values: &[f64]) -> Estimate {
        let n = values.len();
        let m = mean(values);
        let sd = (n > 1).then(|| variance(values).sqrt());
        let ci95 = sd.map(|sd| {
            let half = t_quantile(0.975, (n - 1) as f64) * sd / (n as f64).sqrt();
            (m - half, m + half)
        });
        Estimate {
            n,
            mean: m,
            sd,
            ci95,
        }
    }
}

/// Welch's t test of equal means without assuming equal variances.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub(crate) struct Welch {
    /// `(mean_a - mean_b) / sqrt(s_a^2 / n_a + s_b^2 / n_b)`.
    pub(crate) t: f64,
    /// Welch-Satterthwaite degrees of freedom.
    pub(crate) df: f64,
    /// Two-sided p value from the t distribution with `df` degrees of freedom.
    pub(crate) p: f64,
    /// 95 % confidence interval of `mean_a - mean_b` (`t_{0.975, df}` times the standard error).
    pub(crate) diff_ci95: (f64, f64),
}

/// Welch's test of `a` against `b`; `None` when a group has fewer than two values or both have no
/// spread (the statistic is undefined).
pub(crate) fn welch(a: &[f64], b: &[f64]) -> Option<Welch> {
    if a.len() < 2 || b.len() < 2 {
        return None;
    }
    let (va, vb) = (variance(a) / a.len() as f64, variance(b) / b.len() as f64);
    let se2 = va + vb;
    if se2 <= 0.0 {
        return None;
    }
    let diff = mean(a) - mean(b);
    let t = diff / se2.sqrt();
    let df = se2 * se2 / (va * va / (a.len() - 1) as f64 + vb * vb / (b.len() - 1) as f64);
    let half = t_quantile(0.975, df) * se2.sqrt();
    Some(Welch {
        t,
        df,
        p: t_two_sided_p(t, df),
        diff_ci95: (diff - half, diff + half),
    })
}

/// A permutation test of the difference of means.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub(crate) struct Permutation {
    /// Two-sided p: the share of relabelings whose |mean difference| reaches the observed one.
    pub(crate) p: f64,
    /// Relabelings counted.
    pub(crate) relabelings: u64,
    /// Every relabeling was enumerated (otherwise a seeded random sample, p = (1 + hits) / (1 + n)).
    pub(crate) exact: bool,
}

/// Enumerate every relabeling up to this many; sample this many beyond.
const EXACT_LIMIT: u64 = 1_000_000;
const SAMPLES: u64 = 200_000;

/// The permutation test of `a` against `b` (both non-empty): every way of splitting the pooled
/// values into groups of the original sizes when there are at most a million, otherwise a seeded
/// random sample of relabelings.
pub(crate) fn permutation(a: &[f64], b: &[f64]) -> Permutation {
    let pooled: Vec<f64> = a.iter().chain(b).copied().collect();
    let (na, total) = (a.len(), pooled.iter().sum::<f64>());
    let observed = (mean(a) - mean(b)).abs();
    // Relabelings whose difference equals the observed one up to rounding count as reaching it.
    let reaches = |sum_a: f64| {
        let d = (sum_a / na as f64 - (total - sum_a) / b.len() as f64).abs();
        d >= observed - 1e-9 * (1.0 + observed)
    };
    let count = binomial(pooled.len() as u64, na as u64);
    if count <= EXACT_LIMIT {
        let mut hits = 0u64;
        for_each_subset_sum(&pooled, na, &mut |s| hits += u64::from(reaches(s)));
        Permutation {
            p: hits as f64 / count as f64,
            relabelings: count,
            exact: true,
        }
    } else {
        let mut rng = SplitMix64(0x5eed);
        let mut idx: Vec<usize> = (0..pooled.len()).collect();
        let mut hits = 0u64;
        for _ in 0..SAMPLES {
            // Partial Fisher-Yates: the first `na` slots are a uniform random subset.
            for i in 0..na {
                let j = i + (rng.next() % (idx.len() - i) as u64) as usize;
                idx.swap(i, j);
            }
            hits += u64::from(reaches(idx[..na].iter().map(|&i| pooled[i]).sum()));
        }
        Permutation {
            p: (1 + hits) as f64 / (1 + SAMPLES) as f64,
            relabelings: SAMPLES,
            exact: false,
        }
    }
}

/// Calls `f` with the sum of every `k`-element subset of `v`.
fn for_each_subset_sum(v: &[f64], k: usize, f: &mut impl FnMut(f64)) {
    fn rec(v: &[f64], k: usize, start: usize, sum: f64, f: &mut impl FnMut(f64)) {
        if k == 0 {
            f(sum);
            return;
        }
        for i in start..=v.len() - k {
            rec(v, k - 1, i + 1, sum + v[i], f);
        }
    }
    rec(v, k, 0, 0.0, f);
}

/// `n choose k`, saturating at `u64::MAX`.
fn binomial(n: u64, k: u64) -> u64 {
    let k = k.min(n - k);
    let mut acc: u128 = 1;
    for i in 0..k {
        // Exact: the product of i + 1 consecutive integers is divisible by (i + 1)!.
        acc = acc * u128::from(n - i) / u128::from(i + 1);
        if acc > u128::from(u64::MAX) {
            return u64::MAX;
        }
    }
    acc as u64
}

struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
}

/// `P(|T| >= |t|)` for Student's t with `df` degrees of freedom.
pub(crate) fn t_two_sided_p(t: f64, df: f64) -> f64 {
    if !t.is_finite() {
        return if t.is_nan() { f64::NAN } else { 0.0 };
    }
    beta_inc(df / 2.0, 0.5, df / (df + t * t))
}

/// The `q` quantile (0.5 <= q < 1) of Student's t with `df` degrees of freedom, by bisection of
/// the distribution function (monotone, so 200 halvings reach full precision).
pub(crate) fn t_quantile(q: f64, df: f64) -> f64 {
    let upper_tail = 1.0 - q;
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    while t_two_sided_p(hi, df) / 2.0 > upper_tail {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if t_two_sided_p(mid, df) / 2.0 > upper_tail {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The regularized incomplete beta function `I_x(a, b)` for a, b > 0 and 0 <= x <= 1: the
/// continued fraction of `I_x(a, b)` (modified Lentz), taken directly where it converges fast
/// (`x < (a + 1) / (a + b + 2)`) and through `I_x(a, b) = 1 - I_{1-x}(b, a)` otherwise.
pub(crate) fn beta_inc(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x < (a + 1.0) / (a + b + 2.0) {
        ln_front.exp() * beta_fraction(a, b, x) / a
    } else {
        1.0 - ln_front.exp() * beta_fraction(b, a, 1.0 - x) / b
    }
}

/// The continued fraction `1 / (1 + d1 / (1 + d2 / (1 + ...)))` of the incomplete beta function,
/// `d_{2m+1} = -(a + m)(a + b + m) x / ((a + 2m)(a + 2m + 1))`,
/// `d_{2m} = m (b - m) x / ((a + 2m - 1)(a + 2m))`.
fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let clamp = |v: f64| if v.abs() < TINY { TINY } else { v };
    let mut c = 1.0;
    let mut d = 1.0 / clamp(1.0 - (a + b) * x / (a + 1.0));
    let mut f = d;
    for m in 1..10_000 {
        let m = f64::from(m);
        let even = m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m));
        d = 1.0 / clamp(1.0 + even * d);
        c = clamp(1.0 + even / c);
        f *= d * c;
        let odd = -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0));
        d = 1.0 / clamp(1.0 + odd * d);
        c = clamp(1.0 + odd / c);
        let delta = d * c;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    f
}

/// `ln Gamma(x)` for x > 0: the Lanczos approximation (g = 7, nine coefficients), below 1/2
/// through the reflection formula; relative error about 1e-15.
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
    if x < 0.5 {
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let t = x + G + 0.5;
    let sum = C[1..]
        .iter()
        .enumerate()
        .fold(C[0], |acc, (i, c)| acc + c / (x + (i + 1) as f64));
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + sum.ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Held-out mean returns (seeds 100..149) of the three `fuzzy` and three `rate` runs of
    /// docs/runs/compare.json.
    const FUZZY: [f64; 3] = [27.256082484319123, 26.864472029737755, 24.506541933082325];
    const RATE: [f64; 3] = [24.57644111587183, 22.981772350567827, 17.596005395767218];

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    // Golden values below were computed independently with SciPy 1.17.1:
    // scipy.special.betainc, scipy.stats.t.ppf, scipy.stats.ttest_ind(a, b, equal_var=False),
    // and a brute-force enumeration in Python (itertools.combinations) for the permutation p.

    #[test]
    fn incomplete_beta_matches_scipy() {
        for (a, b, x, want) in GOLDEN_BETA {
            let got = beta_inc(a, b, x);
            assert!(
                close(got, want, 1e-12),
                "I_{x}({a}, {b}) = {got}, want {want}"
            );
        }
        assert_eq!(beta_inc(2.0, 3.0, 0.0), 0.0);
        assert_eq!(beta_inc(2.0, 3.0, 1.0), 1.0);
    }

    #[test]
    fn t_quantiles_match_scipy() {
        for (df, want) in GOLDEN_T975 {
            let got = t_quantile(0.975, df);
            assert!(
                close(got, want, 1e-10),
                "t_0.975({df}) = {got}, want {want}"
            );
        }
    }

    #[test]
    fn interval_is_the_student_t_interval() {
        let e = Estimate::of(&FUZZY);
        assert_eq!(e.n, 3);
        assert!(close(e.mean, GOLDEN_FUZZY_MEAN, 1e-14));
        assert!(close(e.sd.unwrap(), GOLDEN_FUZZY_SD, 1e-12));
        let (lo, hi) = e.ci95.unwrap();
        assert!(
            close(lo, GOLDEN_FUZZY_CI.0, 1e-10) && close(hi, GOLDEN_FUZZY_CI.1, 1e-10),
            "{lo} {hi}"
        );
        let one = Estimate::of(&[3.0]);
        assert_eq!((one.mean, one.sd, one.ci95), (3.0, None, None));
    }

    #[test]
    fn welch_matches_scipy() {
        let w = welch(&FUZZY, &RATE).unwrap();
        assert!(close(w.t, GOLDEN_WELCH_FR.0, 1e-12), "{w:?}");
        assert!(close(w.df, GOLDEN_WELCH_FR.1, 1e-12), "{w:?}");
        assert!(close(w.p, GOLDEN_WELCH_FR.2, 1e-10), "{w:?}");
        let w = welch(&UNEQUAL_A, &UNEQUAL_B).unwrap();
        assert!(close(w.t, GOLDEN_WELCH_UNEQUAL.0, 1e-12), "{w:?}");
        assert!(close(w.df, GOLDEN_WELCH_UNEQUAL.1, 1e-12), "{w:?}");
        assert!(close(w.p, GOLDEN_WELCH_UNEQUAL.2, 1e-10), "{w:?}");
        let (lo, hi) = w.diff_ci95;
        assert!(
            close(lo, GOLDEN_WELCH_UNEQUAL_CI.0, 1e-10)
                && close(hi, GOLDEN_WELCH_UNEQUAL_CI.1, 1e-10)
        );
        assert_eq!(welch(&[1.0], &RATE), None);
        assert_eq!(welch(&[1.0, 1.0], &[2.0, 2.0]), None);
    }

    #[test]
    fn permutation_p_counts_every_relabeling() {
        // 20 ways to split six values 3 + 3; four reach the observed |difference| 4.49: the
        // observed split, the one swapping 24.51 and 24.58 (difference 4.51), and their mirrors.
        // (0.1 would be the one-sided p.)
        let p = permutation(&FUZZY, &RATE);
        assert_eq!((p.relabelings, p.exact), (20, true));
        assert!(close(p.p, 0.2, 1e-15), "{p:?}");
        let p = permutation(&UNEQUAL_A, &UNEQUAL_B);
        assert_eq!((p.relabelings, p.exact), (56, true));
        assert!(close(p.p, GOLDEN_PERM_UNEQUAL, 1e-15), "{p:?}");
        // Ties: every relabeling of identical values reaches the observed difference 0.
        assert_eq!(permutation(&[1.0, 1.0], &[1.0, 1.0]).p, 1.0);
    }

    #[test]
    fn large_groups_are_sampled_reproducibly() {
        let a: Vec<f64> = (0..20).map(f64::from).collect();
        let b: Vec<f64> = (0..20).map(|i| f64::from(i) + 10.0).collect();
        let p = permutation(&a, &b);
        assert!(!p.exact && p.relabelings == SAMPLES);
        assert_eq!(p, permutation(&a, &b));
        // Means differ by 10 on a spread of about 6 per group: far in the tail.
        assert!(p.p < 1e-3, "{p:?}");
    }

    const UNEQUAL_A: [f64; 5] = [1.2, 3.4, 2.2, 5.1, 4.4];
    const UNEQUAL_B: [f64; 3] = [0.3, 1.9, 2.0];
    /// (a, b, x, I_x(a, b)).
    const GOLDEN_BETA: [(f64, f64, f64, f64); 6] = [
        (2.5, 0.5, 0.3, 0.018927124071945658),
        (0.5, 0.5, 0.7, 0.6309898804344546),
        (10.0, 3.0, 0.9, 0.889130022255),
        (1.0, 0.5, 0.999, 0.9683772233983162),
        (30.0, 0.5, 0.2, 1.2265219714158866e-22),
        (1.5, 0.5, 0.95, 0.7176856442107858),
    ];
    /// (df, t_0.975(df)).
    const GOLDEN_T975: [(f64, f64); 7] = [
        (1.0, 12.706204736174694),
        (2.0, 4.302652729749462),
        (3.0, 3.1824463052837078),
        (4.0, 2.7764451051977934),
        (3.7, 2.8675207071911895),
        (30.0, 2.0422724563012378),
        (1000.0, 1.9623390808264083),
    ];
    const GOLDEN_FUZZY_MEAN: f64 = 26.209032149046397;
    const GOLDEN_FUZZY_SD: f64 = 1.487344744376505;
    const GOLDEN_FUZZY_CI: (f64, f64) = (22.514262979167064, 29.90380131892573);
    /// (t, df, p) of fuzzy against rate.
    const GOLDEN_WELCH_FR: (f64, f64, f64) =
        (1.9699515590811054, 2.643777040919258, 0.15569738739911165);
    const GOLDEN_WELCH_UNEQUAL: (f64, f64, f64) =
        (2.0705900190763207, 5.951453913171068, 0.08420023135054165);
    const GOLDEN_WELCH_UNEQUAL_CI: (f64, f64) = (-0.34240138310467816, 4.062401383104677);
    /// 8 of the 56 relabelings of 5 + 3 values.
    const GOLDEN_PERM_UNEQUAL: f64 = 8.0 / 56.0;

    #[test]
    fn p_values_read() {
        assert_eq!(p_text(0.15569), "0.156");
        assert_eq!(p_text(3.6e-5), "3.6e-5");
    }

    #[test]
    fn binomials() {
        assert_eq!(binomial(6, 3), 20);
        assert_eq!(binomial(10, 5), 252);
        assert_eq!(binomial(8, 0), 1);
        assert_eq!(binomial(200, 100), u64::MAX);
    }
}
