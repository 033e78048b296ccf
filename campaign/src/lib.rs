//! # campaign — Monte Carlo missions for the tracking-MPC service
//!
//! The `tmpc-campaign` tool (behind `scripts/campaign.sh`) in three steps, each usable
//! alone so that a scheduler can run the middle one:
//!
//! * [`generator`] + [`case`] — `generate`: seeded missions (random box maps with a
//!   guaranteed free corridor, random starts and targets, optional wind and noise), each
//!   a self-contained scenario folder, and the case list `cases.txt` / `cases.json`;
//! * [`run`] — `run --index I` runs one case (what a GNU-parallel job, a Slurm array
//!   task or a Kubernetes indexed pod calls); `run` alone runs all on a worker pool;
//! * [`merge`] + [`plots`] — `merge`: `campaign.json`, `campaign.csv` and histograms,
//!   every failed case with the command that replays it.

pub mod case;
pub mod generator;
pub mod merge;
pub mod plots;
pub mod run;
