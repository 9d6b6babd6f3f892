//! The device layer: the car's firmware logic and what a firmware build is made of.
//!
//! - [`car`]: the car's dimensions and the planning step the presets and GrBAL share;
//! - [`firmware`]: the board-independent firmware ([`firmware::Device`]: controller step, transition log,
//!   model slots, the protocol's car side), run by the virtual MCU and by the Cortex-M firmware;
//! - [`flash`]: the two model slots and the fail-safe boot rule;
//! - [`grbal`]: GrBAL on the car: adapting the image's network on the log ring before every step;
//! - [`presets`]: the car ensembles, actors and planner configurations the firmware is built for;
//! - [`probe`]: golden-test inputs and the firmware's report format.
//!
//! A board boots a [`firmware::Device`] on its flash and feeds it frames and observations; everything else
//! is this layer's job. It is the top layer: it uses every other one, and none uses it.

pub mod car;
pub mod firmware;
pub mod flash;
pub mod grbal;
pub mod presets;
pub mod probe;
