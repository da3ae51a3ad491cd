//! The study's analysis of a set of runs: per variant and checkpoint the mean and 95 % interval
//! over training seeds of return, crash rate and mean speed, from the held-out runtime evaluation
//! and from the training-time evaluations; the pairwise tests of the paper's comparisons;
//! seed-averaged learning curves; action histograms; and the paper's claims (Sec. V) beside ours.

use std::collections::BTreeMap;

use serde::Serialize;

use super::runs::{ACTIONS, Checkpoint, HeldOut, Run};
use super::stats::{Estimate, Permutation, Welch, permutation, welch};

/// Variants in table order; others follow in order of appearance.
const VARIANT_ORDER: [&str; 6] = ["ann", "rate", "fuzzy", "fuzzy-nodec", "analog-in", "gauss"];

/// The ablations of the fuzzy network (paper Sec. V).
pub(crate) const ABLATIONS: [&str; 3] = ["fuzzy-nodec", "analog-in", "gauss"];

/// The comparisons tested: (a, b) tests a against b.
const PAIRS: [(&str, &str); 6] = [
    ("fuzzy", "rate"),
    ("fuzzy", "ann"),
    ("rate", "ann"),
    ("fuzzy-nodec", "fuzzy"),
    ("analog-in", "fuzzy"),
    ("gauss", "fuzzy"),
];

/// A difference counts as significant when both tests give p below this.
pub(crate) const ALPHA: f64 = 0.05;

/// The three metrics of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Metric {
    /// Mean episode return.
    Return,
    /// Fraction of episodes ending in a collision.
    CrashRate,
    /// Mean ego speed [m/s].
    MeanSpeed,
}

impl Metric {
    /// All three, in table order.
    pub(crate) const ALL: [Metric; 3] = [Metric::Return, Metric::CrashRate, Metric::MeanSpeed];

    /// File and CSV name.
    pub(crate) fn key(self) -> &'static str {
        match self {
            Metric::Return => "return",
            Metric::CrashRate => "crash_rate",
            Metric::MeanSpeed => "mean_speed",
        }
    }

    /// Axis and table label.
    pub(crate) fn label(self) -> &'static str {
        match self {
            Metric::Return => "mean return",
            Metric::CrashRate => "crash rate",
            Metric::MeanSpeed => "mean speed [m/s]",
        }
    }
}

/// Where a table's figures come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum Source {
    /// Greedy episodes on the held-out seeds through the runtime (never seen by selection).
    HeldOut,
    /// The trainer's evaluations in `eval.jsonl` (the seeds model selection used).
    Training,
}

/// Everything known about one run (or a model outside a run folder).
#[derive(Clone, Debug)]
pub(crate) struct Subject {
    /// Run folder name (or the model folder for a lone model).
    pub(crate) name: String,
    /// Variant name.
    pub(crate) variant: String,
    /// The metric files, for runs.
    pub(crate) run: Option<Run>,
    /// Held-out evaluations by checkpoint.
    pub(crate) heldout: BTreeMap<Checkpoint, HeldOut>,
}

impl Subject {
    fn value(&self, source: Source, checkpoint: Checkpoint, metric: Metric) -> Option<f64> {
        match source {
            Source::HeldOut => {
                let h = self.heldout.get(&checkpoint)?;
                Some(match metric {
                    Metric::Return => h.mean_return,
                    Metric::CrashRate => h.crash_rate,
                    Metric::MeanSpeed => h.mean_speed,
                })
            }
            Source::Training => {
                let r = self.run.as_ref()?.row(checkpoint)?;
                Some(match metric {
                    Metric::Return => r.mean_return,
                    Metric::CrashRate => r.crash_rate,
                    Metric::MeanSpeed => r.mean_speed,
                })
            }
        }
    }
}

/// One metric of one variant over its runs.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct MetricSummary {
    /// Which metric.
    pub(crate) metric: Metric,
    /// One value per run, in `runs` order.
    pub(crate) values: Vec<f64>,
    /// Mean and interval over the runs.
    pub(crate) estimate: Estimate,
}

/// One variant's row of a table.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct VariantRow {
    /// Variant name.
    pub(crate) variant: String,
    /// Its runs with figures in this table.
    pub(crate) runs: Vec<String>,
    /// Return, crash rate, mean speed.
    pub(crate) metrics: Vec<MetricSummary>,
}

impl VariantRow {
    /// The summary of `metric`.
    pub(crate) fn metric(&self, metric: Metric) -> &MetricSummary {
        self.metrics
            .iter()
            .find(|m| m.metric == metric)
            .expect("every row holds every metric")
    }
}

/// A test of variant `a` against variant `b` on one metric.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct PairTest {
    /// The variants (or other groups) compared.
    pub(crate) a: String,
    pub(crate) b: String,
    /// The metric.
    pub(crate) metric: Metric,
    /// Runs per group.
    pub(crate) n_a: usize,
    pub(crate) n_b: usize,
    /// `mean_a - mean_b`.
    pub(crate) diff: f64,
    /// Welch's t test (`None` below two runs in a group or without spread).
    pub(crate) welch: Option<Welch>,
    /// The exact permutation test.
    pub(crate) permutation: Permutation,
    /// Both tests give p < [`ALPHA`].
    pub(crate) significant: bool,
}

impl PairTest {
    /// Tests `va` (group `a`) against `vb` (group `b`), both non-empty.
    pub(crate) fn of(a: &str, b: &str, metric: Metric, va: &[f64], vb: &[f64]) -> PairTest {
        let w = welch(va, vb);
        let perm = permutation(va, vb);
        PairTest {
            a: a.to_owned(),
            b: b.to_owned(),
            metric,
            n_a: va.len(),
            n_b: vb.len(),
            diff: super::stats::mean(va) - super::stats::mean(vb),
            significant: w.is_some_and(|w| w.p < ALPHA) && perm.p < ALPHA,
            welch: w,
            permutation: perm,
        }
    }
}

/// Per variant and the tests, for one source and checkpoint.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Table {
    /// Where the figures come from.
    pub(crate) source: Source,
    /// Which checkpoint of each run.
    pub(crate) checkpoint: Checkpoint,
    /// The episodes behind each run's figure, in words.
    pub(crate) seeds: String,
    /// One row per variant with figures.
    pub(crate) rows: Vec<VariantRow>,
    /// The comparisons of [`PAIRS`] whose variants both have rows, for each metric.
    pub(crate) tests: Vec<PairTest>,
}

impl Table {
    /// The row of `variant`.
    pub(crate) fn row(&self, variant: &str) -> Option<&VariantRow> {
        self.rows.iter().find(|r| r.variant == variant)
    }

    /// The test of `a` against `b` on `metric`.
    pub(crate) fn test(&self, a: &str, b: &str, metric: Metric) -> Option<&PairTest> {
        self.tests
            .iter()
            .find(|t| t.a == a && t.b == b && t.metric == metric)
    }
}

/// One evaluation step of a seed-averaged learning curve.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct CurvePoint {
    /// Environment steps.
    pub(crate) step: u64,
    /// Mean and interval over the runs evaluated at this step.
    pub(crate) estimate: Estimate,
}

/// A variant's learning curve of one metric, from every run's `eval.jsonl`.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Curve {
    /// Variant name.
    pub(crate) variant: String,
    /// The metric.
    pub(crate) metric: Metric,
    /// In step order.
    pub(crate) points: Vec<CurvePoint>,
}

/// How a variant's models chose their actions in the held-out episodes at one checkpoint.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct ActionRow {
    /// Variant name.
    pub(crate) variant: String,
    /// Which checkpoint.
    pub(crate) checkpoint: Checkpoint,
    /// Runs with action counts.
    pub(crate) runs: Vec<String>,
    /// Decisions counted, per action in `Action::ALL` order, summed over runs and episodes.
    pub(crate) counts: [u64; ACTIONS],
    /// Per action the share of decisions, one value per run.
    pub(crate) shares: Vec<Vec<f64>>,
    /// Per action the mean share and its interval over runs.
    pub(crate) share_estimates: Vec<Estimate>,
}

/// What became of one of the paper's claims here.
#[derive(Clone, Debug, Serialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum Verdict {
    /// The claimed difference is significant in the claimed direction.
    Holds,
    /// A significant difference against the claim.
    Differs,
    /// No significant difference at these numbers of runs.
    NotSignificant {
        /// Runs per group (smallest).
        n: usize,
    },
    /// The runs or counts needed are missing.
    NotMeasured,
}

impl Verdict {
    /// In words.
    pub(crate) fn text(&self) -> String {
        match self {
            Verdict::Holds => "holds".into(),
            Verdict::Differs => "differs".into(),
            Verdict::NotSignificant { n } => format!("not significant at n = {n}"),
            Verdict::NotMeasured => "not measured".into(),
        }
    }
}

/// A claim of the paper and ours.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Claim {
    /// The paper's claim (Sec. V).
    pub(crate) paper: String,
    /// What the runs show.
    pub(crate) ours: String,
    /// The verdict.
    pub(crate) verdict: Verdict,
}

/// The whole analysis.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Analysis {
    /// Variants in table order.
    pub(crate) variants: Vec<String>,
    /// One table per source and checkpoint that has figures.
    pub(crate) tables: Vec<Table>,
    /// Learning curves per variant and metric.
    pub(crate) curves: Vec<Curve>,
    /// Action histograms per variant and checkpoint, where the held-out evaluation counted them.
    pub(crate) actions: Vec<ActionRow>,
    /// The evaluation the claims are judged on, in words.
    pub(crate) claims_basis: String,
    /// The paper's claims beside ours.
    pub(crate) claims: Vec<Claim>,
}

/// The variants of `subjects` in table order.
fn variant_order(subjects: &[Subject]) -> Vec<String> {
    let mut order: Vec<String> = VARIANT_ORDER
        .iter()
        .filter(|v| subjects.iter().any(|s| s.variant == **v))
        .map(|v| (*v).to_owned())
        .collect();
    for s in subjects {
        if !order.contains(&s.variant) {
            order.push(s.variant.clone());
        }
    }
    order
}

/// The tables, tests, curves and action histograms of `subjects`, with no claims judged yet
/// ([`super::analyse`] adds them); `heldout_seeds` describes the held-out episodes in words.
pub(crate) fn tabulate(subjects: &[Subject], heldout_seeds: &str) -> Analysis {
    let variants = variant_order(subjects);
    let mut tables = Vec::new();
    for source in [Source::HeldOut, Source::Training] {
        for checkpoint in Checkpoint::ALL {
            let seeds = match source {
                Source::HeldOut => heldout_seeds.to_owned(),
                Source::Training => training_seeds(subjects),
            };
            let table = table(subjects, &variants, source, checkpoint, seeds);
            if !table.rows.is_empty() {
                tables.push(table);
            }
        }
    }
    let curves = curves(subjects, &variants);
    let actions = actions(subjects, &variants);
    Analysis {
        variants,
        tables,
        curves,
        actions,
        claims_basis: String::new(),
        claims: Vec::new(),
    }
}

/// The training-time evaluation seeds in words, from the runs' last rows.
fn training_seeds(subjects: &[Subject]) -> String {
    let mut kinds: Vec<(u64, u64)> = subjects
        .iter()
        .filter_map(|s| s.run.as_ref()?.last())
        .map(|r| (r.first_seed, r.episodes))
        .collect();
    kinds.sort_unstable();
    kinds.dedup();
    let words: Vec<String> = kinds
        .iter()
        .map(|(first, n)| format!("{n} episodes on seeds {first}..{}", first + n - 1))
        .collect();
    format!("{} (the seeds model selection used)", words.join(", "))
}

fn table(
    subjects: &[Subject],
    variants: &[String],
    source: Source,
    checkpoint: Checkpoint,
    seeds: String,
) -> Table {
    let rows: Vec<VariantRow> = variants
        .iter()
        .filter_map(|variant| {
            let members: Vec<&Subject> = subjects
                .iter()
                .filter(|s| &s.variant == variant)
                .filter(|s| s.value(source, checkpoint, Metric::Return).is_some())
                .collect();
            if members.is_empty() {
                return None;
            }
            let metrics = Metric::ALL
                .into_iter()
                .map(|metric| {
                    let values: Vec<f64> = members
                        .iter()
                        .filter_map(|s| s.value(source, checkpoint, metric))
                        .collect();
                    MetricSummary {
                        metric,
                        estimate: Estimate::of(&values),
                        values,
                    }
                })
                .collect();
            Some(VariantRow {
                variant: variant.clone(),
                runs: members.iter().map(|s| s.name.clone()).collect(),
                metrics,
            })
        })
        .collect();
    let mut tests = Vec::new();
    for (a, b) in PAIRS {
        let (Some(ra), Some(rb)) = (
            rows.iter().find(|r| r.variant == a),
            rows.iter().find(|r| r.variant == b),
        ) else {
            continue;
        };
        for metric in Metric::ALL {
            let (va, vb) = (&ra.metric(metric).values, &rb.metric(metric).values);
            tests.push(PairTest::of(a, b, metric, va, vb));
        }
    }
    Table {
        source,
        checkpoint,
        seeds,
        rows,
        tests,
    }
}

/// Per variant and metric, the mean and interval over runs at every step any run evaluated.
fn curves(subjects: &[Subject], variants: &[String]) -> Vec<Curve> {
    let mut out = Vec::new();
    for variant in variants {
        let runs: Vec<&Run> = subjects
            .iter()
            .filter(|s| &s.variant == variant)
            .filter_map(|s| s.run.as_ref())
            .collect();
        if runs.is_empty() {
            continue;
        }
        let mut steps: Vec<u64> = runs
            .iter()
            .flat_map(|r| r.evals.iter().map(|e| e.step))
            .collect();
        steps.sort_unstable();
        steps.dedup();
        for metric in Metric::ALL {
            let points = steps
                .iter()
                .map(|&step| {
                    let values: Vec<f64> = runs
                        .iter()
                        .filter_map(|r| r.evals.iter().find(|e| e.step == step))
                        .map(|e| match metric {
                            Metric::Return => e.mean_return,
                            Metric::CrashRate => e.crash_rate,
                            Metric::MeanSpeed => e.mean_speed,
                        })
                        .collect();
                    CurvePoint {
                        step,
                        estimate: Estimate::of(&values),
                    }
                })
                .collect();
            out.push(Curve {
                variant: variant.clone(),
                metric,
                points,
            });
        }
    }
    out
}

/// Action counts per variant and checkpoint, from held-out evaluations that counted them.
fn actions(subjects: &[Subject], variants: &[String]) -> Vec<ActionRow> {
    let mut out = Vec::new();
    for checkpoint in Checkpoint::ALL {
        for variant in variants {
            let counted: Vec<(&str, [u64; ACTIONS])> = subjects
                .iter()
                .filter(|s| &s.variant == variant)
                .filter_map(|s| {
                    let h = s.heldout.get(&checkpoint)?;
                    let mut sum = [0u64; ACTIONS];
                    for episode in &h.actions {
                        for (s, c) in sum.iter_mut().zip(episode) {
                            *s += c;
                        }
                    }
                    (sum.iter().sum::<u64>() > 0).then_some((s.name.as_str(), sum))
                })
                .collect();
            if counted.is_empty() {
                continue;
            }
            let mut counts = [0u64; ACTIONS];
            for (_, c) in &counted {
                for (t, v) in counts.iter_mut().zip(c) {
                    *t += v;
                }
            }
            let shares: Vec<Vec<f64>> = (0..ACTIONS)
                .map(|a| {
                    counted
                        .iter()
                        .map(|(_, c)| c[a] as f64 / c.iter().sum::<u64>() as f64)
                        .collect()
                })
                .collect();
            out.push(ActionRow {
                variant: variant.clone(),
                checkpoint,
                runs: counted.iter().map(|(n, _)| (*n).to_owned()).collect(),
                counts,
                share_estimates: shares.iter().map(|v| Estimate::of(v)).collect(),
                shares,
            });
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::analysis::runs::{EvalRow, RunSpec};

    /// A run of `variant` whose evaluations at steps 100 and 200 have the given returns, and,
    /// when `heldout` is given, a held-out evaluation of its selected checkpoint.
    pub(crate) fn subject(
        name: &str,
        variant: &str,
        returns: [f64; 2],
        heldout: Option<(f64, [u64; ACTIONS])>,
    ) -> Subject {
        let evals = returns
            .iter()
            .enumerate()
            .map(|(i, &r)| EvalRow {
                step: 100 * (i as u64 + 1),
                mean_return: r,
                mean_speed: 20.0 + r / 10.0,
                crash_rate: 1.0 - r / 40.0,
                env_steps_per_s: 10.0,
                episodes: 20,
                first_seed: 0,
            })
            .collect();
        let mut held = BTreeMap::new();
        if let Some((ret, actions)) = heldout {
            held.insert(
                Checkpoint::Selected,
                HeldOut {
                    model: format!("{name}/best").into(),
                    variant: variant.into(),
                    mean_return: ret,
                    crash_rate: 0.5,
                    mean_speed: 25.0,
                    returns: vec![ret],
                    speeds: vec![25.0],
                    actions: vec![actions],
                },
            );
        }
        Subject {
            name: name.into(),
            variant: variant.into(),
            run: Some(Run {
                name: name.into(),
                dir: name.into(),
                spec: RunSpec {
                    variant: variant.into(),
                    seed: 0,
                    preset_name: "cpu".into(),
                    commit: "abc".into(),
                },
                evals,
            }),
            heldout: held,
        }
    }

    #[test]
    fn tables_group_by_variant_in_paper_order_and_test_the_pairs() {
        let s = [
            subject("f1", "fuzzy", [10.0, 20.0], Some((21.0, [1, 2, 3, 4, 0]))),
            subject("r1", "rate", [12.0, 11.0], Some((11.0, [0, 0, 0, 0, 10]))),
            subject("f2", "fuzzy", [14.0, 18.0], Some((19.0, [1, 2, 3, 4, 0]))),
            subject("r2", "rate", [9.0, 10.0], None),
        ];
        let a = tabulate(&s, "held-out");
        assert_eq!(a.variants, ["rate", "fuzzy"]);
        // Held-out selected, training last, training selected (no held-out `last`).
        let kinds: Vec<(Source, Checkpoint)> =
            a.tables.iter().map(|t| (t.source, t.checkpoint)).collect();
        assert_eq!(
            kinds,
            [
                (Source::HeldOut, Checkpoint::Selected),
                (Source::Training, Checkpoint::Last),
                (Source::Training, Checkpoint::Selected)
            ]
        );
        let held = &a.tables[0];
        assert_eq!(held.row("rate").unwrap().runs, ["r1"]);
        let fuzzy = held.row("fuzzy").unwrap().metric(Metric::Return);
        assert_eq!(
            (fuzzy.values.clone(), fuzzy.estimate.mean),
            (vec![21.0, 19.0], 20.0)
        );
        let t = held.test("fuzzy", "rate", Metric::Return).unwrap();
        assert_eq!((t.n_a, t.n_b, t.diff), (2, 1, 9.0));
        assert!(t.welch.is_none() && !t.significant);
        // Training, selected: fuzzy's best rows are 20 and 18; rate's 12 and 10.
        let sel = &a.tables[2];
        assert_eq!(
            sel.row("fuzzy").unwrap().metric(Metric::Return).values,
            [20.0, 18.0]
        );
        assert_eq!(
            sel.row("rate").unwrap().metric(Metric::Return).values,
            [12.0, 10.0]
        );
        assert_eq!(sel.tests.len(), 3, "one pair, three metrics");
        // Curves: fuzzy's return at step 100 is the mean of 10 and 14.
        let c = a
            .curves
            .iter()
            .find(|c| c.variant == "fuzzy" && c.metric == Metric::Return)
            .unwrap();
        assert_eq!(c.points[0].step, 100);
        assert_eq!(c.points[0].estimate.mean, 12.0);
        assert!(c.points[0].estimate.ci95.is_some());
        // Actions: summed over runs; shares per run.
        let f = a.actions.iter().find(|r| r.variant == "fuzzy").unwrap();
        assert_eq!(f.counts, [2, 4, 6, 8, 0]);
        assert_eq!(f.shares[3], [0.4, 0.4]);
        let r = a.actions.iter().find(|r| r.variant == "rate").unwrap();
        assert_eq!((r.runs.len(), r.shares[4][0]), (1, 1.0));
    }
}
