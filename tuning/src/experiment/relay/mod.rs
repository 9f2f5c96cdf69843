//! Relay feedback with an artificial delay after the relay (relay paper
//! Fig. 1, eq. 4-5), and the search over the delay that places the limit
//! cycle at a target frequency (section 2), with two extra tests around it
//! for the phase slope.
//!
//! `test.rs`: one test ([`RelayTest`]); `search.rs`: the search over tests
//! ([`RelaySearch`]).

mod search;
mod test;

pub(crate) use search::interpolate_at_target;
pub use search::{RelaySearch, RelaySearchResult, RelaySearchSettings};
pub use test::{RelayResult, RelaySettings, RelayTest};
