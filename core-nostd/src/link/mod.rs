//! The link layer: what crosses the serial line between the host and the car, and what is stored of it.
//!
//! - [`cobs`], [`protocol`]: the framing (COBS + postcard + CRC-32C) and the request/response messages;
//! - [`log`]: transition records and the car's fixed-capacity log ring buffer;
//! - [`logfile`]: the file the car's records are uploaded into (readers and writers with feature `std`);
//! - `client` (feature `std`): the host's side of the protocol over any byte stream, with resends.
//!
//! The car answers frames with the device layer's `Device::on_frame`; the host sends them with
//! `client::Link::request`. Every type that crosses the link is defined here or below: the layer uses the
//! image ([`crate::image`]) and control ([`crate::control`]) layers, never the device layer.

#[cfg(feature = "std")]
pub mod client;
pub mod cobs;
pub mod log;
pub mod logfile;
pub mod protocol;
