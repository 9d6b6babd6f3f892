//! Serial-link mode (feature `serial-link`): the car's firmware logic (`pacoh_core::device::firmware::Device`) on the
//! board's UART0, for hardware-in-the-loop runs where the plant is simulated on the host and every control
//! step arrives as a `ControlStep` request.
//!
//! Board glue, each access documented:
//! - UART0 is the CMSDK APB UART of the mps2-an386 at `0x4000_4000` (QEMU connects it to `-serial`);
//! - the two model slots are the 256 KiB model region of `memory.x` (`0x000C_0000`), split in halves. On the
//!   board that is SSRAM standing in for flash: programming is a byte store, and NOR semantics (bits only
//!   cleared) are kept by the code, as on real flash.

use pacoh_core::device::firmware::{Device, DeviceConfig};
use pacoh_core::device::flash::{Flash, FlashError, Slot};
use pacoh_core::link::protocol::FrameReader;

/// UART0 registers.
const UART0: usize = 0x4000_4000;
const UART_DATA: usize = UART0;
const UART_STATE: usize = UART0 + 0x04;
const UART_CTRL: usize = UART0 + 0x08;
const UART_BAUDDIV: usize = UART0 + 0x10;
/// STATE bits.
const TX_FULL: u32 = 1;
const RX_FULL: u32 = 2;

/// Start of the slots (the model region of `memory.x`).
const SLOTS: usize = 0x000C_0000;
/// Bytes per slot: half the model region.
pub const SLOT_LEN: usize = 128 * 1024;
/// Log records held.
const LOG: usize = pacoh_core::device::presets::SERIAL_LINK_LOG;
/// The longest GrBAL window adapted on: the memory reserved for it (a flash commit refuses longer windows
/// with `grbal-window-exceeds-log`, so that every GrBAL image it takes can plan).
const GRBAL_WINDOW: usize = pacoh_core::device::presets::SERIAL_LINK_GRBAL_WINDOW;

// Both slots must hold an image of this firmware's architecture (the 2×64 ensemble's 185 KB does not fit a
// 128 KiB half of the model region: that build would refuse every image).
const _: () = assert!(
    4 * pacoh_core::device::presets::CAR_PARTICLES
        * pacoh_core::model::mlp::mlp_params(crate::IN, crate::WIDTH, crate::DEPTH, crate::OUT)
        + 2048
        <= SLOT_LEN - 16,
    "serial-link: the model image does not fit a slot (build it without width64)"
);

fn read_reg(addr: usize) -> u32 {
    // SAFETY: `addr` is one of the UART0 registers above, a valid, aligned MMIO word on this board.
    unsafe { core::ptr::read_volatile(addr as *const u32) }
}

fn write_reg(addr: usize, v: u32) {
    // SAFETY: as in `read_reg`; the UART registers written here have no memory-safety effect.
    unsafe { core::ptr::write_volatile(addr as *mut u32, v) }
}

fn uart_init() {
    write_reg(UART_BAUDDIV, 16);
    write_reg(UART_CTRL, 0b11); // TX and RX enabled
}

fn uart_put(b: u8) {
    while read_reg(UART_STATE) & TX_FULL != 0 {}
    write_reg(UART_DATA, u32::from(b));
}

fn uart_get() -> Option<u8> {
    (read_reg(UART_STATE) & RX_FULL != 0).then(|| read_reg(UART_DATA) as u8)
}

/// The two slots in the model region.
struct RegionFlash;

impl RegionFlash {
    fn base(slot: Slot) -> usize {
        SLOTS + slot.index() * SLOT_LEN
    }
}

impl Flash for RegionFlash {
    fn slot_len(&self) -> usize {
        SLOT_LEN
    }

    fn slot(&self, slot: Slot) -> &[u8] {
        // SAFETY: the slot lies inside the 256 KiB model region that memory.x reserves (nothing else is linked
        // there), it always exists, u8 has no alignment or validity requirement, and it is only written
        // through `&mut self` (erase/program), so no write happens while this shared borrow lives.
        unsafe { core::slice::from_raw_parts(Self::base(slot) as *const u8, SLOT_LEN) }
    }

    fn erase(&mut self, slot: Slot) -> Result<(), FlashError> {
        let base = Self::base(slot);
        for i in 0..SLOT_LEN {
            // SAFETY: inside the slot (see `slot`); `&mut self` guarantees no outstanding borrow.
            unsafe { core::ptr::write_volatile((base + i) as *mut u8, 0xFF) };
        }
        Ok(())
    }

    fn program(&mut self, slot: Slot, offset: usize, data: &[u8]) -> Result<(), FlashError> {
        let end = offset
            .checked_add(data.len())
            .ok_or(FlashError::OutOfRange)?;
        if end > SLOT_LEN {
            return Err(FlashError::OutOfRange);
        }
        let current = self
            .slot(slot)
            .get(offset..end)
            .ok_or(FlashError::OutOfRange)?;
        if current.iter().zip(data).any(|(&d, &s)| d & s != s) {
            return Err(FlashError::NotErased);
        }
        let base = Self::base(slot) + offset;
        for (i, &b) in data.iter().enumerate() {
            // SAFETY: bounds checked above; `&mut self` guarantees no outstanding borrow.
            unsafe {
                let p = (base + i) as *mut u8;
                core::ptr::write_volatile(p, core::ptr::read_volatile(p) & b);
            }
        }
        Ok(())
    }
}

/// Serves the protocol on UART0 forever.
pub fn run(obs_dim: usize, action_dim: usize, control_period_us: u32) -> ! {
    uart_init();
    let cfg = DeviceConfig {
        obs_dim,
        action_dim,
        expected_arch: Some(crate::CarEnsemble::arch(
            pacoh_core::Activation::Relu,
            pacoh_core::Target::Delta,
        )),
        control_period_us,
        grbal_window: GRBAL_WINDOW,
        target: Some(crate::TARGET.code()),
    };
    let mut device = Device::<RegionFlash, LOG>::boot(RegionFlash, cfg);
    let mut reader = FrameReader::new();
    // Model episodes plan with the iCEM configuration that fits the target's 30 Hz loop.
    let mut storage = [0.0f32; pacoh_core::device::presets::COMPACT_PLAN_STORAGE];
    // GrBAL images adapt their network on up to GRBAL_WINDOW transitions before every step.
    let mut grbal =
        [0.0f32; pacoh_core::device::grbal::grbal_storage_len(crate::WIDTH, GRBAL_WINDOW)];
    let mut planner =
        pacoh_core::device::presets::CarPlanner::new(crate::DEVICE_PLAN, &mut storage[..], 0).map(
            |p| {
                p.with_grbal(&mut grbal[..])
                    .with_kernel::<crate::dsp::Smlad>()
            },
        );
    let mut deepest = 0;
    loop {
        let Some(b) = uart_get() else { continue };
        if let Some(frame) = reader.push(b) {
            let answer = match planner.as_mut() {
                Ok(p) => device.on_frame_with(frame, p),
                Err(_) => device.on_frame(frame),
            };
            for &o in answer {
                uart_put(o);
            }
            // The stack's high-water mark, on semihosting stdout whenever it rises (QEMU's stand-in for
            // a debugger reading it).
            let (used, size) = crate::stack::used();
            if used > deepest {
                deepest = used;
                if let Ok(mut out) = cortex_m_semihosting::hio::hstdout() {
                    let _ = core::fmt::Write::write_fmt(
                        &mut out,
                        format_args!("STACK used {used} size {size}\n"),
                    );
                }
            }
        }
    }
}
