//! Input admission: which of the received inputs the plant obeys.
//!
//! Anybody who can open `P/input` can publish on it (a second run on the same
//! prefix, a stale instance, a tool), so an input is applied only if
//! 1. its `token` is admitted by the plant's run token ([`RunToken::admits`]);
//! 2. its `seq` is the awaited one (lockstep: the state k just published; realtime:
//!    newer than the last applied input and not newer than the last published state);
//! 3. it passes [`Input::check`] (dimension, status code, finite values).
//!
//! Everything else is discarded and counted by kind ([`Discarded`]); a discarded
//! input never ends the wait for a step, so a foreign or malformed input that
//! arrives first cannot pre-empt the controller's valid one ([`Pending`] keeps the
//! candidates of one step and decides at its end). The one exception keeps a broken
//! controller from stalling every lockstep step for the full timeout: a malformed
//! input from the publisher whose input was applied last (iceoryx2's unique
//! publisher id, [`PublisherId`]) ends the wait at once and is rejected, as before.
//! The publisher id is a hint, not a gate: a valid input from another publisher is
//! still applied (a restarted controller has a new publisher), and the changes are
//! counted ([`InputGate::publisher_changes`]).

use std::time::{Duration, Instant};

use common::msg::Input;
use common::token::RunToken;
use serde::Serialize;

use crate::sim::{Simulator, flags};

/// The unique id of the publisher an input came from (0 where unknown, e.g. in-process links).
pub type PublisherId = u128;

/// Inputs discarded without being applied, by kind (`plant_summary.json`, `discarded_inputs`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Discarded {
    /// Stamped with a token this run does not admit (another run, a stray tool).
    pub foreign_token: u64,
    /// Wrong dimension, non-finite value or unknown status code.
    pub malformed: u64,
    /// A sequence number the plant is not awaiting (newer than the published state).
    pub wrong_seq: u64,
}

/// The sequence numbers a loop accepts now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Awaited {
    /// Lockstep: exactly the state k just published (lower: stale, higher: wrong).
    Exactly(u64),
    /// Realtime: newer than the last applied input (`after`), at most the published state.
    Range {
        /// Seq of the last applied input, if any.
        after: Option<u64>,
        /// Seq of the last published state.
        upto: u64,
    },
}

/// What [`InputGate::classify`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Admitted, awaited and well-formed: may be applied.
    Valid,
    /// Admitted and awaited, but fails [`Input::check`]; `from_controller` if it came
    /// from the publisher of the last applied input.
    Malformed {
        /// Sent by the publisher whose input was applied last.
        from_controller: bool,
    },
    /// An older seq than awaited (a duplicate answer to a re-published state): ignored.
    Stale,
    /// A seq the plant is not awaiting.
    WrongSeq,
    /// A token this run does not admit.
    Foreign,
}

const KINDS: usize = 3;
const LOG_EVERY: Duration = Duration::from_secs(1);

/// Token, dimension and the latched controller publisher; counts what it discards.
#[derive(Debug, Clone)]
pub struct InputGate {
    token: RunToken,
    nu: usize,
    controller: Option<PublisherId>,
    discarded: Discarded,
    publisher_changes: u64,
    last_log: [Option<Instant>; KINDS],
}

impl InputGate {
    /// A gate for a plant with `nu` inputs in the run `token`.
    pub fn new(token: RunToken, nu: usize) -> Self {
        InputGate {
            token,
            nu,
            controller: None,
            discarded: Discarded::default(),
            publisher_changes: 0,
            last_log: [None; KINDS],
        }
    }

    /// The plant's run token (stamped into every state).
    pub fn token(&self) -> RunToken {
        self.token
    }

    /// The discard counters so far.
    pub fn discarded(&self) -> Discarded {
        self.discarded
    }

    /// How often the applied input came from another publisher than the one before.
    pub fn publisher_changes(&self) -> u64 {
        self.publisher_changes
    }

    /// Classifies `inp` from publisher `from` and counts discards (logging at most once
    /// per second per kind).
    pub fn classify(&mut self, inp: &Input, from: PublisherId, awaited: Awaited) -> Verdict {
        if !self.token.admits(inp.token) {
            self.discarded.foreign_token += 1;
            self.log(0, || {
                format!(
                    "input seq {} with token {} discarded: not this run's token",
                    inp.seq, inp.token
                )
            });
            return Verdict::Foreign;
        }
        let (stale, ahead) = match awaited {
            Awaited::Exactly(k) => (inp.seq < k, inp.seq > k),
            Awaited::Range { after, upto } => (after.is_some_and(|a| inp.seq <= a), inp.seq > upto),
        };
        if stale {
            return Verdict::Stale;
        }
        if ahead {
            self.discarded.wrong_seq += 1;
            self.log(1, || {
                format!("input seq {} discarded: not awaited ({awaited:?})", inp.seq)
            });
            return Verdict::WrongSeq;
        }
        if let Err(e) = inp.check(self.nu) {
            self.discarded.malformed += 1;
            self.log(2, || format!("input seq {} rejected: {e}", inp.seq));
            return Verdict::Malformed {
                from_controller: self.controller == Some(from),
            };
        }
        Verdict::Valid
    }

    /// Whether `from` published the input applied last.
    pub fn is_controller(&self, from: PublisherId) -> bool {
        self.controller == Some(from)
    }

    /// Notes that an input from `from` was applied.
    pub fn applied(&mut self, from: PublisherId) {
        if self.controller.is_some_and(|c| c != from) {
            self.publisher_changes += 1;
            tracing::info!("inputs now come from another publisher");
        }
        self.controller = Some(from);
    }

    fn log(&mut self, kind: usize, msg: impl FnOnce() -> String) {
        let now = Instant::now();
        if self.last_log[kind].is_none_or(|t| now.duration_since(t) >= LOG_EVERY) {
            self.last_log[kind] = Some(now);
            tracing::warn!("{}", msg());
        }
    }
}

/// A received input with its loop latency (µs) and publisher.
#[derive(Debug, Clone, Copy)]
pub struct Candidate {
    /// The message.
    pub input: Input,
    /// Loop latency at reception, µs.
    pub latency_us: Option<f64>,
    /// Its publisher.
    pub from: PublisherId,
}

/// The candidates for one step: the valid input to apply, else a malformed one to
/// reject; and how many inputs were discarded meanwhile.
#[derive(Debug, Clone, Copy, Default)]
pub struct Pending {
    valid: Option<Candidate>,
    invalid: Option<(Candidate, bool)>,
    discarded: u32,
}

/// How [`Pending::offer`] treats a second valid input for the same step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Keep {
    /// The first (lockstep: the answer to state k), unless a later one comes from the
    /// controller's publisher and the first did not.
    First,
    /// The newest (realtime).
    Newest,
}

impl Pending {
    /// Offers a classified input.
    pub fn offer(&mut self, gate: &InputGate, v: Verdict, c: Candidate, keep: Keep) {
        match v {
            Verdict::Valid => {
                let replace = match (&self.valid, keep) {
                    (None, _) | (Some(_), Keep::Newest) => true,
                    (Some(old), Keep::First) => {
                        !gate.is_controller(old.from) && gate.is_controller(c.from)
                    }
                };
                if replace {
                    self.valid = Some(c);
                }
            }
            Verdict::Malformed { from_controller } => {
                self.discarded += 1;
                if self.invalid.is_none_or(|(_, ctl)| from_controller || !ctl) {
                    self.invalid = Some((c, from_controller));
                }
            }
            Verdict::Foreign | Verdict::WrongSeq => self.discarded += 1,
            Verdict::Stale => {}
        }
    }

    /// Whether the step is decided: a valid input, or a malformed one from the
    /// controller's own publisher (waiting longer would not help).
    pub fn settled(&self) -> bool {
        self.valid.is_some() || self.invalid.is_some_and(|(_, ctl)| ctl)
    }

    /// Whether any input was received for this step (valid or malformed).
    pub fn answered(&self) -> bool {
        self.valid.is_some() || self.invalid.is_some()
    }

    /// Applies the step's decision to `sim` and clears it: the valid input (saturated), a
    /// rejection of the malformed one (last good input held), or `None` if nothing
    /// usable came (the caller counts a miss). Returns (flags, input seq, latency).
    pub fn decide(
        &mut self,
        sim: &mut Simulator,
        gate: &mut InputGate,
    ) -> Option<(u32, u64, Option<f64>)> {
        let p = std::mem::take(self);
        let (mut fl, c, others) = if let Some(c) = p.valid {
            gate.applied(c.from);
            (sim.set_input(c.input.values()), c, p.discarded)
        } else if let Some((c, _)) = p.invalid {
            (sim.reject(), c, p.discarded.saturating_sub(1))
        } else {
            // Nothing usable: keep the discard count for [`Pending::miss_flags`].
            self.discarded = p.discarded;
            return None;
        };
        if others > 0 {
            fl |= flags::DISCARDED;
        }
        Some((fl, c.input.seq, c.latency_us))
    }

    /// The discard flag for a step that ends without a usable input.
    pub fn miss_flags(&mut self) -> u32 {
        let p = std::mem::take(self);
        if p.discarded > 0 { flags::DISCARDED } else { 0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::InputStatus;

    fn input(seq: u64, u: &[f64], token: u64) -> Input {
        let mut i = Input::new(seq, u, InputStatus::Optimal);
        i.token = token;
        i
    }

    #[test]
    fn gate_admits_only_the_token_the_seq_and_well_formed_inputs() {
        let mut g = InputGate::new(RunToken::new(7), 2);
        let k = Awaited::Exactly(5);
        assert_eq!(g.classify(&input(5, &[1.0, 2.0], 7), 1, k), Verdict::Valid);
        assert_eq!(
            g.classify(&input(5, &[1.0, 2.0], 0), 1, k),
            Verdict::Foreign
        );
        assert_eq!(
            g.classify(&input(5, &[1.0, 2.0], 8), 1, k),
            Verdict::Foreign
        );
        assert_eq!(g.classify(&input(4, &[1.0, 2.0], 7), 1, k), Verdict::Stale);
        assert_eq!(
            g.classify(&input(6, &[1.0, 2.0], 7), 1, k),
            Verdict::WrongSeq
        );
        let bad = [
            input(5, &[f64::NAN, 2.0], 7),
            input(5, &[1.0], 7),
            Input {
                status: 9,
                ..input(5, &[1.0, 2.0], 7)
            },
        ];
        for b in &bad {
            assert_eq!(
                g.classify(b, 1, k),
                Verdict::Malformed {
                    from_controller: false
                }
            );
        }
        g.applied(1);
        assert_eq!(
            g.classify(&bad[0], 1, k),
            Verdict::Malformed {
                from_controller: true
            }
        );
        let d = g.discarded();
        assert_eq!((d.foreign_token, d.wrong_seq, d.malformed), (2, 1, 4));
        // Realtime: newer than the last applied, not newer than the published state.
        let r = Awaited::Range {
            after: Some(3),
            upto: 5,
        };
        assert_eq!(g.classify(&input(3, &[0.0; 2], 7), 1, r), Verdict::Stale);
        assert_eq!(g.classify(&input(4, &[0.0; 2], 7), 1, r), Verdict::Valid);
        assert_eq!(g.classify(&input(6, &[0.0; 2], 7), 1, r), Verdict::WrongSeq);
        // No token: every sender is admitted.
        let mut open = InputGate::new(RunToken::NONE, 2);
        assert_eq!(
            open.classify(&input(5, &[1.0, 2.0], 99), 1, k),
            Verdict::Valid
        );
    }

    #[test]
    fn a_discarded_input_never_pre_empts_the_valid_one() {
        let g = InputGate::new(RunToken::new(7), 2);
        let c = |u: &[f64], tok| Candidate {
            input: input(0, u, tok),
            latency_us: None,
            from: 2,
        };
        let mut p = Pending::default();
        let mut gate = g.clone();
        for (inp, tok) in [(&[12.0, 12.0][..], 0), (&[f64::NAN, 0.0][..], 7)] {
            let cand = c(inp, tok);
            let v = gate.classify(&cand.input, cand.from, Awaited::Exactly(0));
            p.offer(&gate, v, cand, Keep::First);
            assert!(!p.settled(), "a foreign or malformed input ended the wait");
        }
        let cand = Candidate {
            from: 3,
            ..c(&[0.5, -0.5], 7)
        };
        let v = gate.classify(&cand.input, cand.from, Awaited::Exactly(0));
        p.offer(&gate, v, cand, Keep::First);
        assert!(p.settled());
        let s = crate::sim::SimSettings {
            ts: 0.1,
            substeps: 1,
            seed: 0,
            x0: vec![0.0; 8],
            process_std: vec![],
            measurement_std: vec![],
            wind: vec![],
            u_min: vec![-1.0; 2],
            u_max: vec![1.0; 2],
            safe_input: vec![0.0; 2],
            failsafe: Default::default(),
        };
        let mut sim =
            Simulator::new(Box::new(models::BallPlate::new(Default::default())), &s).unwrap();
        let (fl, seq, _) = p.decide(&mut sim, &mut gate).unwrap();
        assert_eq!((fl, seq), (flags::DISCARDED, 0));
        assert_eq!(sim.input(), &[0.5, -0.5]);
        assert!(gate.is_controller(3));
        // A malformed input from the controller's publisher settles the step as a rejection.
        let bad = Candidate {
            from: 3,
            ..c(&[f64::NAN, 0.0], 7)
        };
        let v = gate.classify(&bad.input, bad.from, Awaited::Exactly(0));
        p.offer(&gate, v, bad, Keep::First);
        assert!(p.settled());
        let (fl, ..) = p.decide(&mut sim, &mut gate).unwrap();
        assert_eq!(fl, flags::REJECTED);
        assert_eq!(sim.input(), &[0.5, -0.5], "last good input held");
        assert!(p.decide(&mut sim, &mut gate).is_none(), "cleared");
    }
}
