//! # firmware-sim
//!
//! The car's side of PACOH-RL, simulated: plant models that stand in for the physical systems, a virtual
//! microcontroller that runs `pacoh-core`'s firmware logic ([`pacoh_core::device::firmware`]) against them, the
//! serial link on a socket, data collection, and the runner of the real Cortex-M4F firmware
//! (`firmware-sim/firmware`, a separate package built for `thumbv7em-none-eabihf`) under `qemu-system-arm`.
//!
//! - [`plant`]: RC car, pendulum, cart-pole (f64, seeded), their task distributions and named settings;
//! - [`vmcu`]: the virtual MCU (controller step at the control rate, emulated A/B flash, log ring) and an
//!   in-process byte stream to it;
//! - [`serve`]: the virtual MCU on a Unix socket (`firmware-sim serve`);
//! - [`collect`]: episodes → log files, as the car uploads them (`firmware-sim collect`);
//! - [`rollout`]: a plant stepped from outside (`firmware-sim rollout`);
//! - [`oracle`]: iCEM on the true plant (the ceiling) and the shared episode loop;
//! - [`hil`]: hardware in the loop: the plant here, the controller step in QEMU over the serial protocol;
//! - [`qemu`]: build the firmware, boot it with an image in its model slot, parse what it prints;
//! - [`elf`]: flash and RAM use of the firmware, and its symbols;
//! - [`cycles`]: Cortex-M4 cycle estimates of the firmware's hot kernels from QEMU's execution trace;
//! - [`golden`]: compute the same probe predictions on the host and compare them.

pub mod collect;
pub mod cycles;
pub mod elf;
pub mod golden;
pub mod hil;
pub mod oracle;
pub mod plant;
pub mod qemu;
pub mod rollout;
pub mod serve;
pub mod vmcu;
