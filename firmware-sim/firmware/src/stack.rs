//! The stack's high-water mark: [`paint`] fills the unused stack with a pattern at boot, [`used`] reads how
//! deep it has been written since (the lowest word that no longer holds the pattern).
//!
//! The stack grows down from the top of RAM (`_stack_start`) towards the end of the static data
//! (`__sheap`: this firmware has no heap). A frame that reserves memory without writing all of it is
//! counted from its lowest written word, so the figure is a lower bound on what the code reserves and exact
//! for what it touches.

/// What an unused stack word holds.
const PAINT: u32 = 0x5AC4_5AC4;
/// Bytes below the painter's own stack pointer left alone (its frame and what it calls).
const MARGIN: usize = 256;

unsafe extern "C" {
    /// End of the static data, start of the (unused) heap: the stack's floor (cortex-m-rt's `link.x`).
    static __sheap: u32;
    /// Initial stack pointer, the top of RAM (cortex-m-rt's `link.x`).
    static _stack_start: u32;
}

/// The stack's floor and top addresses.
fn bounds() -> (usize, usize) {
    // Only the symbols' addresses are taken, never their contents.
    (
        core::ptr::addr_of!(__sheap) as usize,
        core::ptr::addr_of!(_stack_start) as usize,
    )
}

/// Fills the stack from its floor up to just below the current stack pointer with [`PAINT`].
#[inline(never)]
pub fn paint() {
    let (floor, _) = bounds();
    let sp = cortex_m::register::msp::read() as usize;
    let mut a = floor;
    while a + 4 <= sp.saturating_sub(MARGIN) {
        // SAFETY: [floor, sp − MARGIN) is RAM below every live frame (the stack grows down from
        // `_stack_start` and this function's own frame lies within MARGIN of sp), word-aligned
        // (`__sheap` is 4-aligned by link.x), and nothing else uses it.
        unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
        a += 4;
    }
}

/// `(used, size)`: the bytes of stack written since [`paint`] (from the top down to the lowest word that
/// lost the pattern) and the stack's size.
pub fn used() -> (usize, usize) {
    let (floor, top) = bounds();
    let mut a = floor;
    // SAFETY: reads of word-aligned RAM between the floor and the top of the stack.
    while a < top && unsafe { core::ptr::read_volatile(a as *const u32) } == PAINT {
        a += 4;
    }
    (top - a, top - floor)
}
