//! The study's analysis behind `spikedrive compare`: what it reads ([`runs`]), the statistics
//! ([`stats`]), the per-variant tables, tests, curves and action histograms ([`study`]), the
//! paper's claims beside ours ([`claims`]), the pictures ([`figures`]) and the written output
//! ([`output`]: text, CSV, the Markdown results page).

pub(crate) mod claims;
pub(crate) mod figures;
pub(crate) mod output;
pub(crate) mod runs;
pub(crate) mod stats;
pub(crate) mod study;

use study::{Analysis, Subject};

/// The whole analysis of `subjects`: [`study::tabulate`]'s tables, curves and histograms, and the
/// paper's claims judged on them ([`claims`]); `heldout_seeds` describes the held-out episodes.
pub(crate) fn analyse(subjects: &[Subject], heldout_seeds: &str) -> Analysis {
    let mut analysis = study::tabulate(subjects, heldout_seeds);
    (analysis.claims_basis, analysis.claims) = claims::claims(&analysis.tables, &analysis.actions);
    analysis
}

#[cfg(test)]
mod tests {
    use super::analyse;
    use super::study::tests::subject;

    #[test]
    fn verdicts_follow_the_tests() {
        // Five runs each: ann 30 +- 0.5, rate 26.25 +- 0.5 (12.5 % below), fuzzy like ann,
        // gauss far above fuzzy (against the claim); rate takes SLOWER more than the others.
        let mut s = Vec::new();
        for i in 0u32..5 {
            let d = f64::from(i) * 0.25 - 0.5;
            let sl = [0, 1, 1, 1, 6 + u64::from(i)];
            let other = [1, 1, 1, 6, 1 + u64::from(i % 2)];
            s.push(subject(
                &format!("a{i}"),
                "ann",
                [0.0, 30.0 + d],
                Some((30.0 + d, other)),
            ));
            s.push(subject(
                &format!("r{i}"),
                "rate",
                [0.0, 26.25 + d],
                Some((26.25 + d, sl)),
            ));
            s.push(subject(
                &format!("f{i}"),
                "fuzzy",
                [0.0, 30.0 - d],
                Some((30.0 - d, other)),
            ));
            s.push(subject(
                &format!("g{i}"),
                "gauss",
                [0.0, 40.0 + d],
                Some((40.0 + d, other)),
            ));
        }
        let a = analyse(&s, "held-out");
        let verdict = |prefix: &str| {
            a.claims
                .iter()
                .find(|c| c.paper.starts_with(prefix))
                .unwrap_or_else(|| panic!("{prefix}"))
                .verdict
                .text()
        };
        assert_eq!(verdict("rate-coded MM-DSQN about 12.5"), "holds");
        assert_eq!(
            verdict("fuzzy MM-DSQN matches MM-DQN in mean return"),
            "not significant at n = 5"
        );
        assert_eq!(verdict("ablation gauss"), "differs");
        assert_eq!(verdict("ablation fuzzy-nodec"), "not measured");
        // Speeds are all 25 in the held-out rows: no difference.
        assert_eq!(
            verdict("rate-coded MM-DSQN drives slowest"),
            "not significant at n = 5"
        );
        assert_eq!(verdict("rate-coded MM-DSQN over-selects SLOWER"), "holds");
        let gap = a.claims.iter().find(|c| c.paper.contains("12.5")).unwrap();
        assert!(
            gap.ours.starts_with("rate 12.5 % below ann"),
            "{}",
            gap.ours
        );
    }
}
