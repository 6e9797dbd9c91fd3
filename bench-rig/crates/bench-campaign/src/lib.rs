//! Fault campaigns: a base scenario flown over a sweep of failures, payloads, wind, sensor
//! errors, observer tunings, seeds and thresholds, each case judged against the ground truth.
//!
//! - [`spec`]: the campaign file and its cases (the `[sweep]` expanded in `sweep`);
//! - [`engine`]: the two engines (`sim` in this process, `run` as real `bench run`s);
//! - `judging`: the ground truth and `[expect]` (re-exported by [`spec`]);
//! - [`results`]: a case's verdict, confusion matrices, the baseline comparison;
//! - [`companion`]: beyond the seed, the predicted sink's word and its matrices;
//! - [`explain`]: a missed alarm's written cause, and one case's flight analysed;
//! - [`output`]: JUnit, the failure matrix, figures and the summary.

pub mod companion;
pub mod engine;
pub mod explain;
mod judging;
pub mod output;
pub mod results;
pub mod spec;
mod sweep;
