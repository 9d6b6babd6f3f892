//! The board's DSP kernel for the integer path: [`Smlad`], the [`DualMac`] of `pacoh_core::model::quant`
//! as one `SMLAD` instruction (Armv7E-M DSP extension: both the Cortex-M4 and the Cortex-M7 have it).
//!
//! `SMLAD rd, rn, rm, ra` computes `ra + rn[15:0]·rm[15:0] + rn[31:16]·rm[31:16]` with the halves as
//! signed 16-bit values and a wrapping 32-bit sum (it only sets the sticky Q flag on overflow, which the
//! integer encoding rules out). That is [`pacoh_core::model::quant::Portable`]'s arithmetic, so the results
//! are the same bits; LLVM does not emit `SMLAD` for the portable code (it emits `SMLABB` and `SMLATB`).

use pacoh_core::model::quant::DualMac;

/// `SMLAD` as the integer path's multiply-add.
#[derive(Clone, Copy, Debug, Default)]
pub struct Smlad;

impl DualMac for Smlad {
    #[inline(always)]
    fn dual_mac(acc: i32, w: u32, x: u32) -> i32 {
        let r: i32;
        // SAFETY: one register-only instruction of the target's DSP extension; no memory, no stack.
        unsafe {
            core::arch::asm!(
                "smlad {r}, {w}, {x}, {a}",
                r = lateout(reg) r,
                w = in(reg) w,
                x = in(reg) x,
                a = in(reg) acc,
                options(pure, nomem, nostack),
            );
        }
        r
    }
}
