//! cell-bridge: carries rows of the stream table between this host's iceoryx2 and Zenoh, so
//! a Kinect PC, a remote recorder or a line supervisor can join a cell from another host.
//!
//! - [`wire`]: what travels on a route's key, and what the receiving side refuses.
//! - [`offset`]: the clock offset to the exporting peer, measured by round trips.
//! - [`import`]: what an imported sample's header becomes, and when it is held back.
//! - [`route`]: one import route's rules end to end (the checks above, the payload's
//!   validation, the peer's restarts) and the periodic report, apart from Zenoh and shared
//!   memory.
//!
//! Safety stays at the consumer: an imported stream is read like a local one, with the same
//! budgets. A bridge that dies is a dead publisher. The controller never links this crate.

pub mod import;
pub mod offset;
pub mod route;
pub mod wire;
