//! The run token: which messages belong to this run.
//!
//! Every process of one supervised run gets the same random, non-zero 64-bit token in
//! the environment variable [`RUN_TOKEN_ENV`] (decimal). Each stamps it into what it
//! publishes ([`crate::State::token`], [`crate::Input::token`],
//! [`crate::ObstacleSet::token`]) and obeys only messages that carry it, so a second
//! run, a stale instance or a tool publishing on the same prefix cannot steer the
//! plant or blind the controller. The environment of a process is readable only by its
//! user (and root), so the token authenticates the run against other runs and stray
//! tools, not against the same user acting on purpose (see the trust model in
//! `docs/plant-contract.md`).
//!
//! Without the variable (a process started by hand) the token is [`RunToken::NONE`]: the
//! process stamps 0 and admits every sender, as before tokens existed.

/// The environment variable that carries the run token.
pub const RUN_TOKEN_ENV: &str = "TMPC_RUN_TOKEN";

/// Why the run token in the environment is unusable.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TokenError {
    /// Not a decimal u64, or 0 (which means "no token" and must not be given explicitly).
    #[error("{RUN_TOKEN_ENV} = {value:?} is not a non-zero decimal 64-bit integer")]
    Malformed {
        /// The value found.
        value: String,
    },
}

/// The token of this run; 0 ([`RunToken::NONE`]) when the process runs unsupervised.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunToken(u64);

impl RunToken {
    /// No token: stamp 0 and admit every sender.
    pub const NONE: RunToken = RunToken(0);

    /// A given token value (0 is [`RunToken::NONE`]).
    pub fn new(value: u64) -> RunToken {
        RunToken(value)
    }

    /// Parses the decimal form used in [`RUN_TOKEN_ENV`].
    pub fn parse(s: &str) -> Result<RunToken, TokenError> {
        match s.trim().parse::<u64>() {
            Ok(v) if v != 0 => Ok(RunToken(v)),
            _ => Err(TokenError::Malformed {
                value: s.to_string(),
            }),
        }
    }

    /// The token from [`RUN_TOKEN_ENV`], or [`RunToken::NONE`] if it is not set.
    pub fn from_env() -> Result<RunToken, TokenError> {
        match std::env::var(RUN_TOKEN_ENV) {
            Ok(s) => RunToken::parse(&s),
            Err(std::env::VarError::NotPresent) => Ok(RunToken::NONE),
            Err(std::env::VarError::NotUnicode(v)) => Err(TokenError::Malformed {
                value: v.to_string_lossy().into_owned(),
            }),
        }
    }

    /// The value to stamp into outgoing messages.
    pub fn value(self) -> u64 {
        self.0
    }

    /// Whether this process runs with a token (a supervised run).
    pub fn is_set(self) -> bool {
        self.0 != 0
    }

    /// Whether a message stamped `got` belongs to this run: always without a token,
    /// otherwise only on an exact match.
    pub fn admits(self, got: u64) -> bool {
        self.0 == 0 || got == self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_accepts_nonzero_decimal_only() {
        assert_eq!(RunToken::parse("42"), Ok(RunToken::new(42)));
        assert_eq!(
            RunToken::parse(" 18446744073709551615\n").map(RunToken::value),
            Ok(u64::MAX)
        );
        for bad in ["0", "", "-1", "0x2a", "18446744073709551616", "4 2"] {
            let e = RunToken::parse(bad).unwrap_err();
            assert!(e.to_string().contains(RUN_TOKEN_ENV), "{e}");
        }
    }

    #[test]
    fn admits_matches_exactly_unless_none() {
        let t = RunToken::new(7);
        assert!(t.admits(7));
        assert!(!t.admits(0));
        assert!(!t.admits(8));
        assert!(RunToken::NONE.admits(0));
        assert!(RunToken::NONE.admits(12345));
        assert!(!RunToken::NONE.is_set());
    }
}
