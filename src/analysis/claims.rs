//! The paper's claims (Sec. V) beside ours. Each is judged on the selected checkpoints' held-out
//! evaluation where it exists (otherwise on the training-time evaluation of the selected
//! checkpoints), with the rule of [`super::study::ALPHA`]: a difference is significant when Welch's
//! test and the exact permutation test both give p < 0.05.

use super::runs::Checkpoint;
use super::stats::{mean, p_text};
use super::study::{ABLATIONS, ActionRow, Claim, Metric, PairTest, Source, Table, Verdict};

/// The paper's reward gap of the rate-coded MM-DSQN below the MM-DQN.
const PAPER_RATE_GAP: f64 = 0.125;

/// Index of SLOWER in `Action::ALL`.
const SLOWER: usize = 4;

/// The claims, judged on the table they are best judged on, and that table in words.
pub(crate) fn claims(tables: &[Table], actions: &[ActionRow]) -> (String, Vec<Claim>) {
    let Some(table) = tables
        .iter()
        .find(|t| t.source == Source::HeldOut && t.checkpoint == Checkpoint::Selected)
        .or_else(|| {
            tables
                .iter()
                .find(|t| t.source == Source::Training && t.checkpoint == Checkpoint::Selected)
        })
    else {
        return (String::new(), vec![]);
    };
    let basis = format!(
        "{} checkpoints, {}",
        Checkpoint::Selected.name(),
        table.seeds
    );
    let mut out = vec![rate_gap(table)];
    for metric in [Metric::Return, Metric::MeanSpeed] {
        out.push(fuzzy_matches_ann(table, metric));
    }
    for ablation in ABLATIONS {
        out.push(below_fuzzy(table, ablation));
    }
    out.push(rate_extreme(table, Metric::MeanSpeed, "drives slowest"));
    out.push(rate_extreme(table, Metric::CrashRate, "crashes least"));
    out.push(rate_slower(actions));
    (basis, out)
}

fn missing(paper: &str, what: &str) -> Claim {
    Claim {
        paper: paper.to_owned(),
        ours: format!("no runs of {what}"),
        verdict: Verdict::NotMeasured,
    }
}

/// A comparison of two variants that `table` cannot test: names the variants without runs, or
/// says that both have too few for the test.
fn untested(paper: &str, table: &Table, a: &str, b: &str) -> Claim {
    let absent: Vec<&str> = [a, b]
        .into_iter()
        .filter(|v| table.row(v).is_none())
        .collect();
    if absent.is_empty() {
        return Claim {
            paper: paper.to_owned(),
            ours: format!("too few runs of {a} and {b} for a test"),
            verdict: Verdict::NotMeasured,
        };
    }
    missing(paper, &absent.join(" and "))
}

/// p values of a test in words.
fn ps(t: &PairTest) -> String {
    let welch = t.welch.map_or_else(
        || "Welch n/a".to_owned(),
        |w| {
            format!(
                "Welch t = {:.2}, df = {:.1}, p = {}",
                w.t,
                w.df,
                p_text(w.p)
            )
        },
    );
    format!(
        "{welch}; permutation p = {} (n = {} vs {})",
        p_text(t.permutation.p),
        t.n_a,
        t.n_b
    )
}

/// The verdict for a claim that `t.a` is above (`sign` 1) or below (`sign` -1) `t.b`.
fn directional(t: &PairTest, sign: f64) -> Verdict {
    match (t.significant, t.diff * sign > 0.0) {
        (true, true) => Verdict::Holds,
        (true, false) => Verdict::Differs,
        (false, _) => Verdict::NotSignificant {
            n: t.n_a.min(t.n_b),
        },
    }
}

fn rate_gap(table: &Table) -> Claim {
    let paper = "rate-coded MM-DSQN about 12.5 % below MM-DQN in reward";
    let (Some(t), Some(ann)) = (table.test("rate", "ann", Metric::Return), table.row("ann")) else {
        return untested(paper, table, "rate", "ann");
    };
    let ann_mean = ann.metric(Metric::Return).estimate.mean;
    let gap = -t.diff / ann_mean;
    // The 95 % interval of ann - rate, relative to ann's mean.
    let interval = t
        .welch
        .map(|w| (-w.diff_ci95.1 / ann_mean, -w.diff_ci95.0 / ann_mean));
    let verdict = match (t.significant, t.diff < 0.0, interval) {
        (true, true, Some((lo, hi))) if (lo..=hi).contains(&PAPER_RATE_GAP) => Verdict::Holds,
        (true, _, _) => Verdict::Differs,
        (false, _, _) => Verdict::NotSignificant {
            n: t.n_a.min(t.n_b),
        },
    };
    let interval = interval.map_or_else(String::new, |(lo, hi)| {
        format!(
            " (95 % interval {:.1} % to {:.1} %)",
            100.0 * lo,
            100.0 * hi
        )
    });
    Claim {
        paper: paper.into(),
        ours: format!("rate {:.1} % below ann{interval}; {}", 100.0 * gap, ps(t)),
        verdict,
    }
}

fn fuzzy_matches_ann(table: &Table, metric: Metric) -> Claim {
    let paper = format!("fuzzy MM-DSQN matches MM-DQN in {}", metric.label());
    let Some(t) = table.test("fuzzy", "ann", metric) else {
        return untested(&paper, table, "fuzzy", "ann");
    };
    let verdict = if t.significant {
        Verdict::Differs
    } else {
        Verdict::NotSignificant {
            n: t.n_a.min(t.n_b),
        }
    };
    Claim {
        paper,
        ours: format!("fuzzy - ann = {:+.2}; {}", t.diff, ps(t)),
        verdict,
    }
}

fn below_fuzzy(table: &Table, ablation: &str) -> Claim {
    let paper = format!("ablation {ablation} below the full fuzzy network in reward");
    let Some(t) = table.test(ablation, "fuzzy", Metric::Return) else {
        return untested(&paper, table, ablation, "fuzzy");
    };
    Claim {
        paper,
        ours: format!("{ablation} - fuzzy = {:+.2}; {}", t.diff, ps(t)),
        verdict: directional(t, -1.0),
    }
}

/// rate is the lowest in `metric` of the paper's three networks (tested against ann and fuzzy).
fn rate_extreme(table: &Table, metric: Metric, what: &str) -> Claim {
    let paper = format!("rate-coded MM-DSQN {what} (of rate, fuzzy, ann)");
    let Some(rate) = table.row("rate") else {
        return missing(&paper, "rate");
    };
    let others: Vec<PairTest> = table
        .rows
        .iter()
        .filter(|r| r.variant == "ann" || r.variant == "fuzzy")
        .map(|r| {
            PairTest::of(
                "rate",
                &r.variant,
                metric,
                &rate.metric(metric).values,
                &r.metric(metric).values,
            )
        })
        .collect();
    if others.is_empty() {
        return missing(&paper, "ann or fuzzy");
    }
    all_directional(paper, &others, -1.0, |t| {
        format!("rate - {} = {:+.3} ({})", t.b, t.diff, ps(t))
    })
}

/// One verdict from tests that must all go one way: any significant difference against the claim
/// makes it differ, all significant in its favour make it hold.
fn all_directional(
    paper: String,
    tests: &[PairTest],
    sign: f64,
    describe: impl Fn(&PairTest) -> String,
) -> Claim {
    let verdicts: Vec<Verdict> = tests.iter().map(|t| directional(t, sign)).collect();
    let verdict = if verdicts.iter().any(|v| matches!(v, Verdict::Differs)) {
        Verdict::Differs
    } else if verdicts.iter().all(|v| matches!(v, Verdict::Holds)) {
        Verdict::Holds
    } else {
        Verdict::NotSignificant {
            n: tests.iter().map(|t| t.n_a.min(t.n_b)).min().unwrap_or(0),
        }
    };
    let ours: Vec<String> = tests.iter().map(describe).collect();
    Claim {
        paper,
        ours: ours.join("; "),
        verdict,
    }
}

fn rate_slower(actions: &[ActionRow]) -> Claim {
    let paper = "rate-coded MM-DSQN over-selects SLOWER (against fuzzy, ann)".to_owned();
    let selected: Vec<&ActionRow> = actions
        .iter()
        .filter(|a| a.checkpoint == Checkpoint::Selected)
        .collect();
    let Some(rate) = selected.iter().find(|a| a.variant == "rate") else {
        return missing(&paper, "rate with action counts");
    };
    let tests: Vec<PairTest> = selected
        .iter()
        .filter(|a| a.variant == "ann" || a.variant == "fuzzy")
        .map(|a| {
            PairTest::of(
                "rate",
                &a.variant,
                Metric::Return,
                &rate.shares[SLOWER],
                &a.shares[SLOWER],
            )
        })
        .collect();
    if tests.is_empty() {
        return missing(&paper, "ann or fuzzy with action counts");
    }
    let mut claim = all_directional(paper, &tests, 1.0, |t| {
        format!("SLOWER share rate - {} = {:+.3} ({})", t.b, t.diff, ps(t))
    });
    claim.ours = format!(
        "rate's SLOWER share {:.3}; {}",
        mean(&rate.shares[SLOWER]),
        claim.ours
    );
    claim
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::study::tabulate;
    use crate::analysis::study::tests::subject;

    #[test]
    fn a_claim_without_runs_names_only_the_variants_that_have_none() {
        let s = [
            subject("a1", "ann", [30.0, 31.0], Some((30.0, [1, 2, 3, 4, 0]))),
            subject("a2", "ann", [29.0, 32.0], Some((31.0, [1, 2, 3, 4, 0]))),
            subject("r1", "rate", [20.0, 21.0], Some((21.0, [0, 0, 0, 0, 10]))),
        ];
        let a = tabulate(&s, "held-out");
        let (_, judged) = claims(&a.tables, &a.actions);
        let ours = |paper: &str| {
            let c = judged.iter().find(|c| c.paper.starts_with(paper)).unwrap();
            (c.ours.clone(), matches!(c.verdict, Verdict::NotMeasured))
        };
        assert_eq!(
            ours("fuzzy MM-DSQN matches MM-DQN in mean return"),
            ("no runs of fuzzy".to_owned(), true)
        );
        assert_eq!(
            ours("ablation gauss"),
            ("no runs of gauss and fuzzy".to_owned(), true)
        );
        // Both present: measured (not significant at n = 1 against 2).
        let (text, unmeasured) = ours("rate-coded MM-DSQN about 12.5 %");
        assert!(!unmeasured && text.starts_with("rate "), "{text}");
    }
}
