//! Paging of ListStudies and ListTrials: opaque page tokens, page sizes and the state filter.
//!
//! A token is the hex of the last name (studies) or the next id (trials) a page stopped at, so
//! a page is a range scan from it, and a token from another server or a typo is refused with
//! INVALID_ARGUMENT rather than misread.

use crate::error::ServiceError;
use crate::service::Limits;
use robopt_proto::v1 as pb;

const DEFAULT_PAGE_SIZE: u32 = 100;

/// Trial states a ListTrials asks for, as a bit set: a constant-time check per trial,
/// whatever the request's list length.
#[derive(Debug, Clone, Copy)]
pub struct StateFilter(u32);

impl StateFilter {
    /// Whether a trial in `state` belongs on the page (an empty filter admits every state).
    pub fn admits(self, state: i32) -> bool {
        self.0 == 0 || (0..32).contains(&state) && self.0 & (1 << state) != 0
    }
}

/// At most this many entries in ListTrials' `states` (there are four states; repeats are
/// harmless, thousands are not).
const MAX_STATE_FILTERS: usize = 16;

/// The filter for ListTrials' `states`, or INVALID_ARGUMENT naming an unknown state or a list
/// longer than [`MAX_STATE_FILTERS`].
pub fn state_filter(states: &[i32]) -> Result<StateFilter, ServiceError> {
    if states.len() > MAX_STATE_FILTERS {
        return Err(ServiceError::InvalidArgument(format!(
            "states: {} entries; at most {MAX_STATE_FILTERS} (name each state once)",
            states.len()
        )));
    }
    let mut mask = 0;
    for &state in states {
        match pb::TrialState::try_from(state) {
            // UNSPECIFIED is accepted and, as documented, matches nothing.
            Ok(_) => mask |= 1 << state,
            _ => {
                return Err(ServiceError::InvalidArgument(format!(
                    "states: unknown state {state}; use PENDING, COMPLETED, FAILED or STALE"
                )))
            }
        }
    }
    Ok(StateFilter(mask))
}

/// Where a page starts: `None` for the first page, else the value a token of this server
/// encodes; INVALID_ARGUMENT for anything it did not issue.
pub fn decode_page_token(token: &str) -> Result<Option<String>, ServiceError> {
    if token.is_empty() {
        return Ok(None);
    }
    let invalid = || {
        ServiceError::InvalidArgument(format!("page_token {token:?} is not a token this server issued; pass the previous response's next_page_token, or empty for the first page"))
    };
    // Tokens are hex: anything else (multi-byte UTF-8 above all, which byte slicing would
    // split inside a character) is refused before it is sliced.
    if !token.len().is_multiple_of(2) || !token.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(invalid());
    }
    let bytes: Result<Vec<u8>, _> =
        (0..token.len()).step_by(2).map(|i| u8::from_str_radix(&token[i..i + 2], 16)).collect();
    String::from_utf8(bytes.map_err(|_| invalid())?).map(Some).map_err(|_| invalid())
}

/// Where a page of a numbered range (trial ids, data versions) starts: `first` for the first
/// page, else the number a token of this server encodes; INVALID_ARGUMENT for anything else.
pub fn decode_numbered_page_token(token: &str, first: u64) -> Result<u64, ServiceError> {
    match decode_page_token(token)? {
        Some(number) => number.parse::<u64>().map_err(|_| {
            ServiceError::InvalidArgument("page_token is not a token this server issued".into())
        }),
        None => Ok(first),
    }
}

/// The opaque token of a page that stops at `value` (hex of its bytes).
pub fn encode_page_token(value: &str) -> String {
    value.bytes().map(|b| format!("{b:02x}")).collect()
}

/// The number of entries a page holds: the default for 0, INVALID_ARGUMENT above the limit.
pub fn page_size(requested: u32, limits: &Limits) -> Result<usize, ServiceError> {
    if requested > limits.max_page_size {
        return Err(ServiceError::InvalidArgument(format!(
            "page_size {requested} exceeds the limit {}",
            limits.max_page_size
        )));
    }
    Ok(if requested == 0 { DEFAULT_PAGE_SIZE } else { requested } as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_round_trip_and_foreign_ones_are_refused_not_sliced() {
        let token = encode_page_token("study-é/7");
        assert_eq!(decode_page_token(&token).expect("ours"), Some("study-é/7".to_string()));
        assert_eq!(decode_page_token("").expect("first page"), None);
        for foreign in ["é", "abc", "zz", "ff"] {
            assert!(
                matches!(decode_page_token(foreign), Err(ServiceError::InvalidArgument(_))),
                "{foreign:?}"
            );
        }
    }

    #[test]
    fn page_sizes_default_and_cap() {
        let limits = Limits::default();
        assert_eq!(page_size(0, &limits).expect("default"), DEFAULT_PAGE_SIZE as usize);
        assert_eq!(page_size(7, &limits).expect("given"), 7);
        assert!(page_size(limits.max_page_size + 1, &limits).is_err());
    }

    #[test]
    fn the_state_filter_admits_what_was_asked_and_everything_when_empty() {
        let everything = state_filter(&[]).expect("empty");
        let pending = pb::TrialState::Pending as i32;
        let completed = pb::TrialState::Completed as i32;
        assert!(everything.admits(pending) && everything.admits(completed));
        let only_pending = state_filter(&[pending, pending]).expect("repeats are fine");
        assert!(only_pending.admits(pending) && !only_pending.admits(completed));
        assert!(state_filter(&[99]).is_err(), "unknown state");
        assert!(state_filter(&[pending; MAX_STATE_FILTERS + 1]).is_err(), "too many entries");
    }
}
