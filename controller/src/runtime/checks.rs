//! The rules a message must pass before the service core uses it.
//!
//! **States** (in this order; the first failure is the rejection's kind):
//! 1. the run token is admitted ([`common::token::RunToken::admits`]) — else *foreign*;
//! 2. the dimension is nx and every value finite — else *malformed*;
//! 3. `t_sim_ns` = round(seq·Ts) within 1 µs plus one part in 10⁹ (a plant computing
//!    it in integer nanoseconds stays inside), never more than Ts/2; the send stamp
//!    is at most Ts + 1 ms ahead of the receiver's clock — else *clock*;
//! 4. against the last accepted state L (received at t_L): seq = L is a duplicate;
//!    seq = 0 at t = 0 is a plant restart; seq < L went backwards; a jump of n = seq − L
//!    needs n − 1 ≤ (now − t_L + tol) / T, where T is the shortest time in which the
//!    plant advances without an answer (realtime: Ts, tol = Ts + 2 ms; lockstep: the
//!    lockstep timeout, tol = 2 ms) — else *sequence*. The first state of a process is
//!    accepted at any seq. After [`RESYNC_RUN`] consecutive sequence numbers that were
//!    rejected for their sequence alone the sequence is re-anchored on them, so a
//!    state adopted wrongly (a forged restart, a forged first state) cannot lock the
//!    plant out. A single absurd sequence number is never adopted.
//!
//! **Obstacle sets**: the token is admitted, the count and every primitive are valid,
//! and the set answers an accepted state: seq ≤ the newest accepted state (a set one
//! sample ahead is held until its state is accepted; further ahead it is *future*).
//! The first set taken for a state stays; a different one for the same state is
//! *conflicting*; an older set than the one in use is ignored (a late arrival).
//!
//! **Set-points**: dimension ny, finite, |y_i| ≤ [`SETPOINT_LIMIT`], then projected
//! onto the [`OutputBox`].

use common::msg::{ObstacleSet, SetPoint, State};

use super::{RejectKind, Rejection, Runtime};
use crate::design::Design;

/// Consecutive sequence numbers, each rejected for its sequence alone, after which
/// the sequence is re-anchored on them.
pub const RESYNC_RUN: u32 = 3;

/// The largest set-point magnitude taken (SI units): beyond it a value is absurd for
/// any plant this controller designs for, and is rejected instead of projected.
pub const SETPOINT_LIMIT: f64 = 1e12;

/// How an admitted state relates to the last accepted one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// The next state; `missed` states of the plant were never seen before it.
    Next {
        /// Sequence numbers skipped (seq − last − 1).
        missed: u64,
    },
    /// The last accepted state again (a lockstep plant re-publishes while it waits).
    Duplicate,
    /// A plant (re)started at seq 0, t = 0: a new run.
    Restart,
    /// A consistent run of states after rejections: the sequence is re-anchored.
    Resync,
}

/// The box set-points are projected onto: the interval hull of y = C x + D u over the
/// state and input bounds of Z (for the UAV the map, for the ball-on-plate the
/// plate), enlarged on each side by its own width. Targets outside the admissible
/// outputs are legitimate (the offset cost steers to the nearest reachable steady
/// state); the box only keeps the numbers of the QP sane. An output without bounds
/// has an unbounded interval and is not projected.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputBox {
    /// Lower bounds (absolute), −inf where none.
    pub lo: Vec<f64>,
    /// Upper bounds (absolute), +inf where none.
    pub hi: Vec<f64>,
}

impl OutputBox {
    /// The enlarged interval hull of the design's output map over its bounds.
    pub fn from_design(d: &Design) -> OutputBox {
        let mut lo = Vec::with_capacity(d.ny);
        let mut hi = Vec::with_capacity(d.ny);
        for i in 0..d.ny {
            let (l, h) = d.output_interval(i);
            let w = h - l;
            lo.push(l - w);
            hi.push(h + w);
        }
        OutputBox { lo, hi }
    }

    /// Projects `y` onto the box; returns whether anything changed (infinite bounds
    /// never clamp).
    pub fn project(&self, y: &mut [f64]) -> bool {
        let mut changed = false;
        for ((v, &l), &h) in y.iter_mut().zip(&self.lo).zip(&self.hi) {
            if *v < l {
                *v = l;
                changed = true;
            } else if *v > h {
                *v = h;
                changed = true;
            }
        }
        changed
    }
}

impl Runtime {
    /// The largest sequence jump the time since the last accepted state allows.
    fn allowed_jump(&self, elapsed_ns: u64) -> u64 {
        if self.advance_ns <= 0.0 {
            return u64::MAX;
        }
        let n = ((elapsed_ns as f64 + self.advance_tol_ns) / self.advance_ns).floor();
        1 + n.min(1e18) as u64
    }

    /// Whether `t_sim_ns` matches `seq·Ts` (rule 3).
    fn check_clock(&self, st: &State, now_ns: u64) -> Result<(), Rejection> {
        let expected = (st.seq as f64 * self.ts_ns).round();
        let tol = (1e3 + 1e-9 * expected).min(0.5 * self.ts_ns);
        if (st.t_sim_ns as f64 - expected).abs() > tol {
            return Err(Rejection::ClockMismatch {
                seq: st.seq,
                got: st.t_sim_ns,
                expected,
            });
        }
        // A clock skew of more than one period between processes on one host is a fault.
        let slack = self.ts_ns as u64 + 1_000_000;
        if st.stamp_ns > now_ns.saturating_add(slack) {
            return Err(Rejection::FutureStamp {
                stamp: st.stamp_ns,
                ahead_ns: st.stamp_ns - now_ns,
            });
        }
        Ok(())
    }

    /// The rules of the module docs for states; only the re-anchoring run is updated.
    pub(super) fn screen_state(&mut self, st: &State, now_ns: u64) -> Result<Admission, Rejection> {
        if !self.token.admits(st.token) {
            return Err(Rejection::Foreign {
                message: "State",
                got: st.token,
            });
        }
        st.check(self.nx)?;
        self.check_clock(st, now_ns)?;
        let Some((last, t_last)) = self.accepted else {
            return Ok(Admission::Next { missed: 0 });
        };
        if st.seq == last {
            return Ok(Admission::Duplicate);
        }
        if st.seq == 0 && st.t_sim_ns == 0 {
            return Ok(Admission::Restart);
        }
        let err = if st.seq < last {
            Rejection::SeqBackwards { got: st.seq, last }
        } else {
            let allowed = self.allowed_jump(now_ns.saturating_sub(t_last));
            if st.seq - last <= allowed {
                return Ok(Admission::Next {
                    missed: st.seq - last - 1,
                });
            }
            Rejection::SeqJump {
                got: st.seq,
                last,
                allowed,
            }
        };
        let run = match self.chain {
            Some((s, _)) if s == st.seq => return Err(err),
            Some((s, n)) if st.seq == s.wrapping_add(1) => n + 1,
            _ => 1,
        };
        self.chain = Some((st.seq, run));
        if run >= RESYNC_RUN {
            Ok(Admission::Resync)
        } else {
            Err(err)
        }
    }

    /// The rules of the module docs for obstacle sets: `Ok(true)` if the set is now
    /// in use, `Ok(false)` if it is held (one ahead), a duplicate or older.
    pub(super) fn screen_obstacles(&mut self, set: &ObstacleSet) -> Result<bool, Rejection> {
        if !self.token.admits(set.token) {
            return Err(Rejection::Foreign {
                message: "ObstacleSet",
                got: set.token,
            });
        }
        set.check()?;
        let newest = self.accepted.map(|a| a.0);
        let next = newest.map_or(0, |n| n.saturating_add(1));
        if newest.is_none_or(|n| set.seq > n) {
            if set.seq != next {
                return Err(Rejection::FutureSet {
                    seq: set.seq,
                    newest,
                });
            }
            if self
                .early_set
                .replace(*set)
                .is_some_and(|old| !same_set(&old, set))
            {
                self.counters.reject_obstacles(RejectKind::Future);
            }
            return Ok(false);
        }
        match self.obstacles_seq {
            Some(s) if set.seq < s => Ok(false),
            Some(s) if set.seq == s => {
                if set.valid() == self.obstacles.as_slice() {
                    Ok(false)
                } else {
                    Err(Rejection::ConflictingSet { seq: set.seq })
                }
            }
            _ => {
                self.store_set(set);
                Ok(true)
            }
        }
    }

    /// Puts `set` in use (it passed the checks and answers an accepted state), unless
    /// a set for the same or a newer state is already in use.
    pub(super) fn store_set(&mut self, set: &ObstacleSet) {
        if self.obstacles_seq.is_some_and(|s| set.seq <= s) {
            return;
        }
        self.obstacles.clear();
        self.obstacles.extend_from_slice(set.valid());
        self.obstacles_seq = Some(set.seq);
    }

    /// Validates a set-point and takes it as the target, projected onto the output
    /// box; returns whether it was projected.
    pub(super) fn screen_setpoint(&mut self, sp: &SetPoint) -> Result<bool, Rejection> {
        sp.check(self.ny)?;
        if let Some((index, &value)) = sp
            .values()
            .iter()
            .enumerate()
            .find(|(_, v)| v.abs() > SETPOINT_LIMIT)
        {
            return Err(Rejection::AbsurdSetpoint {
                index,
                value,
                limit: SETPOINT_LIMIT,
            });
        }
        self.target.copy_from_slice(sp.values());
        Ok(self.out_box.project(&mut self.target))
    }
}

/// Whether two sets report the same state and primitives (stamps aside).
fn same_set(a: &ObstacleSet, b: &ObstacleSet) -> bool {
    a.seq == b.seq && a.valid() == b.valid()
}
