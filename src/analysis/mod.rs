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
