//! # firmware-sim
//!
//! The car's side of PACOH-RL, simulated. For now this is the runner of the real Cortex-M4F firmware
//! (`firmware-sim/firmware`, a separate package built for `thumbv7em-none-eabihf`) under
//! `qemu-system-arm`, and the check that its outputs equal those of the x86 build of `pacoh-core`
//! bit for bit. Plant models, the virtual MCU and the serial link come with the simulator issue.
//!
//! - [`qemu`]: build the firmware, boot it with an image in its model slot, parse what it prints;
//! - [`elf`]: flash and RAM use of the firmware;
//! - [`golden`]: compute the same probe predictions on the host and compare them.

pub mod elf;
pub mod golden;
pub mod plant;
pub mod qemu;
pub mod rollout;
