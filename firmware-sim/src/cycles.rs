//! Cycle estimates of the firmware's hot kernels, from the instructions QEMU executed.
//!
//! QEMU counts instructions (`-icount shift=0`), not cycles, and on a Cortex-M4 the two differ: a
//! `VMLA.F32` is one instruction and three cycles, a `VMUL.F32` + `VADD.F32` pair two instructions and two
//! cycles, a load two cycles unless it follows another load or store. So the firmware's profile mode
//! (semihosting argument `profile`) runs each kernel once between two calls of its marker function, QEMU
//! logs the run (`-d in_asm,exec,nochain`: the disassembly of every translated block and every block
//! executed, in order), and [`analyse`] cuts the log at the markers and prices every executed instruction
//! with the Cortex-M4 timings of [`m4_cycles`] (the table is in `docs/performance.md`). The instruction
//! count of each segment is the trace's own, and the QEMU tests check it against the SysTick count of the
//! same kernel, so that the model cannot drift from the code it prices.
//!
//! Besides the totals, each [`Segment`] names its hottest block (the one that executed the most
//! instructions: the inner loop of the dense layers) with its instructions, cycles and multiply-adds per
//! pass.

use std::collections::HashMap;
use std::io::BufRead;

use anyhow::{Context, Result, bail};

/// One instruction of a translated block, as QEMU disassembled it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Insn {
    /// Address.
    pub addr: u32,
    /// Size in bytes (2 or 4).
    pub size: u32,
    /// Mnemonic, lower case, with its condition and size suffixes (`vldr`, `vadd.f32`, `ldr.w`, `movhs`).
    pub mnemonic: String,
    /// Operands as printed.
    pub operands: String,
}

/// What an instruction costs and counts as.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Class {
    /// A single load or store (`LDR`, `STR`, `VLDR`, `VSTR` and their variants): pipelines with a neighbour.
    LoadStore,
    /// A multiple load or store (`LDM`, `STM`, `PUSH`, `POP`, `VLDM`, `VSTM`, `VPUSH`, `VPOP`, `LDRD`,
    /// `STRD`).
    LoadStoreMultiple,
    /// A floating-point multiply-accumulate (`VMLA`, `VMLS`, `VNMLA`, `VNMLS`, `VFMA`, …).
    FpMac,
    /// A floating-point multiply (`VMUL`, `VNMUL`).
    FpMul,
    /// Other floating-point arithmetic and moves (`VADD`, `VSUB`, `VMOV`, `VCMP`, `VMRS`, …).
    Fp,
    /// Floating-point division or square root.
    FpDivSqrt,
    /// A branch, taken or not.
    Branch,
    /// Integer division.
    Divide,
    /// Integer multiply-accumulate with a 2-cycle timing (`MLA`, `MLS`).
    MulAcc,
    /// Everything else: data processing, 1-cycle multiplies and the DSP multiply-adds, `IT`.
    Alu,
}

/// The Cortex-M4 pipeline refill of a taken branch (the TRM's `P`, 1 to 3 cycles): 2 assumed.
pub const M4_BRANCH_REFILL: u64 = 2;
/// Cycles assumed for an integer division (the TRM: 2 to 12, depending on the operands).
pub const M4_DIVIDE: u64 = 7;

/// The instruction's class, from its mnemonic.
pub fn classify(mnemonic: &str, operands: &str) -> Class {
    let m = mnemonic.split('.').next().unwrap_or(mnemonic);
    let writes_pc = operands.split(',').next().is_some_and(|d| d.trim() == "pc")
        || (operands.contains("pc}") && (m.starts_with("pop") || m.starts_with("ldm")));
    let fp = |prefixes: &[&str]| prefixes.iter().any(|p| m.starts_with(p));
    if fp(&[
        "vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms", "vfnma", "vfnms",
    ]) {
        Class::FpMac
    } else if fp(&["vmul", "vnmul"]) {
        Class::FpMul
    } else if fp(&["vdiv", "vsqrt"]) {
        Class::FpDivSqrt
    } else if fp(&["vldm", "vstm", "vpush", "vpop"]) {
        Class::LoadStoreMultiple
    } else if fp(&["vldr", "vstr"]) {
        Class::LoadStore
    } else if m.starts_with('v') {
        Class::Fp
    } else if m.starts_with("ldrd") || m.starts_with("strd") {
        Class::LoadStoreMultiple
    } else if m.starts_with("ldm")
        || m.starts_with("stm")
        || m.starts_with("push")
        || m.starts_with("pop")
    {
        if writes_pc {
            Class::Branch
        } else {
            Class::LoadStoreMultiple
        }
    } else if m.starts_with("ldr") || m.starts_with("str") || m.starts_with("ldrex") {
        if writes_pc {
            Class::Branch
        } else {
            Class::LoadStore
        }
    } else if m == "b"
        || m == "bl"
        || m == "bx"
        || m == "blx"
        || m.starts_with("cbz")
        || m.starts_with("cbnz")
        || m.starts_with("tbb")
        || m.starts_with("tbh")
        || (m.starts_with('b') && m.len() <= 4 && is_condition(&m[1..]))
        || ["bx", "blx", "bl"]
            .iter()
            .any(|p| m.strip_prefix(p).is_some_and(is_condition))
    {
        Class::Branch
    } else if m.starts_with("sdiv") || m.starts_with("udiv") {
        Class::Divide
    } else if m.starts_with("mla") || m.starts_with("mls") {
        Class::MulAcc
    } else if writes_pc {
        Class::Branch
    } else {
        Class::Alu
    }
}

/// Whether `s` is a condition code (`eq`, `ne`, …, optionally with a `.w`/`.n` already stripped).
fn is_condition(s: &str) -> bool {
    matches!(
        s,
        "eq" | "ne"
            | "cs"
            | "hs"
            | "cc"
            | "lo"
            | "mi"
            | "pl"
            | "vs"
            | "vc"
            | "hi"
            | "ls"
            | "ge"
            | "lt"
            | "gt"
            | "le"
            | "al"
    )
}

/// Registers in a register list (`{r4, r5, lr}`, `{d8, d9}`, `{s16-s23}`), in words.
fn list_words(operands: &str) -> u64 {
    // Without a list: `LDRD`/`STRD`, two words.
    let (Some(a), Some(b)) = (operands.find('{'), operands.rfind('}')) else {
        return 2;
    };
    let Some(inner) = operands.get(a + 1..b) else {
        return 1;
    };
    inner
        .split(',')
        .map(|r| {
            let r = r.trim();
            let words = if r.starts_with('d') { 2 } else { 1 };
            match r.split_once('-') {
                Some((lo, hi)) => {
                    match (
                        reg_number(lo).parse::<u64>(),
                        reg_number(hi.trim()).parse::<u64>(),
                    ) {
                        (Ok(l), Ok(h)) if h >= l => (h - l + 1) * words,
                        _ => words,
                    }
                }
                None => words,
            }
        })
        .sum::<u64>()
        .max(1)
}

/// Whether a single load or store is a load.
fn is_load(mnemonic: &str) -> bool {
    mnemonic.starts_with("ldr") || mnemonic.starts_with("vldr")
}

/// The number of a register name (`s16` → `16`).
fn reg_number(r: &str) -> &str {
    r.trim_start_matches(|c: char| c.is_ascii_alphabetic())
}

/// Cycles of one instruction on a Cortex-M4 (technical reference manual, r0p1: Table 3-1 for the core,
/// Table 7-1 for the FPU), not counting a taken branch's refill ([`M4_BRANCH_REFILL`]) and the pipelining
/// of neighbouring single loads and stores (a single load or store right after a single *load* costs 1, not
/// 2; nothing pipelines after a store), which [`analyse`] adds from the execution order.
pub fn m4_cycles(class: Class, mnemonic: &str, operands: &str) -> u64 {
    let m = mnemonic.split('.').next().unwrap_or(mnemonic);
    match class {
        // A return that pops or loads the pc: 1 + N (2 for a single load), the refill on top.
        Class::Branch if m.starts_with("pop") || m.starts_with("ldm") => 1 + list_words(operands),
        Class::Branch if m.starts_with("ldr") || m.starts_with("tbb") || m.starts_with("tbh") => 2,
        Class::LoadStore => 2,
        Class::LoadStoreMultiple => 1 + list_words(operands),
        Class::FpMac => 3,
        Class::FpDivSqrt => 14,
        Class::Divide => M4_DIVIDE,
        Class::MulAcc => 2,
        Class::FpMul | Class::Fp | Class::Branch | Class::Alu => 1,
    }
}

/// Registers an operand list names (`r0`–`r12`, `sp`, `lr`, `pc`, `s0`–`s31`, `d0`–`d15`), a `d` register
/// as its two `s` halves, in order of appearance.
fn registers(operands: &str) -> Vec<String> {
    let mut out = Vec::new();
    for tok in operands.split(|c: char| !(c.is_ascii_alphanumeric())) {
        let t = tok.to_ascii_lowercase();
        let num = |p: &str| t.strip_prefix(p).and_then(|n| n.parse::<u32>().ok());
        if matches!(t.as_str(), "sp" | "lr" | "pc" | "fp" | "ip" | "sb" | "sl") {
            out.push(t.clone());
        } else if let Some(n) = num("r").filter(|n| *n <= 15) {
            out.push(format!("r{n}"));
        } else if let Some(n) = num("s").filter(|n| *n <= 31) {
            out.push(format!("s{n}"));
        } else if let Some(n) = num("d").filter(|n| *n <= 15) {
            out.push(format!("s{}", 2 * n));
            out.push(format!("s{}", 2 * n + 1));
        }
    }
    out
}

/// The registers an instruction writes (its first operand; both halves of a `d` register), for
/// instructions that write one; stores, compares, branches and multiple transfers write none the model
/// tracks.
fn destinations(i: &Insn, class: Class) -> Vec<String> {
    let m = i.mnemonic.as_str();
    let writes_none = matches!(class, Class::Branch | Class::LoadStoreMultiple)
        || m.starts_with("str")
        || m.starts_with("vstr")
        || m.starts_with("cmp")
        || m.starts_with("cmn")
        || m.starts_with("tst")
        || m.starts_with("teq")
        || m.starts_with("vcmp")
        || m.starts_with("it");
    if writes_none {
        return Vec::new();
    }
    registers(i.operands.split(',').next().unwrap_or(""))
}

/// Whether two neighbouring instructions may issue in the same cycle in the Cortex-M7 model of
/// [`m7_block_cycles`].
fn m7_pairs(a: (&Insn, Class), b: (&Insn, Class)) -> bool {
    use Class::*;
    let memory = |c: Class| matches!(c, LoadStore | LoadStoreMultiple);
    let float = |c: Class| matches!(c, FpMac | FpMul | Fp | FpDivSqrt);
    let slow = |c: Class| matches!(c, FpDivSqrt | Divide | LoadStoreMultiple);
    let returns = |i: &Insn| i.mnemonic.starts_with("pop") || i.mnemonic.starts_with("ldm");
    if returns(a.0) || returns(b.0) {
        return false;
    }
    if (memory(a.1) && memory(b.1)) || (float(a.1) && float(b.1)) || slow(a.1) || slow(b.1) {
        return false;
    }
    if a.1 == Branch || matches!(a.0.mnemonic.as_str(), m if m.starts_with("it")) {
        return false;
    }
    // The second may not read what the first writes.
    let read = registers(&b.0.operands);
    !destinations(a.0, a.1).iter().any(|d| read.contains(d))
}

/// Estimated Cortex-M7 cycles of one pass through `insns`, in order: at most two instructions issue per
/// cycle, as a pair when `m7_pairs` allows (not two memory accesses, not two floating-point operations,
/// no division or multiple transfer, not after a branch or `IT`, the second not reading the first's
/// result); division and square root 14 cycles, integer division [`M4_DIVIDE`], a multiple transfer
/// `1 + ⌈words/2⌉` (64-bit memory interface), every branch predicted (no refill). Arm publishes no
/// per-instruction timings for the Cortex-M7; this is a model of its dual issue, not a measurement.
pub fn m7_block_cycles(insns: &[Insn]) -> u64 {
    let classes: Vec<Class> = insns
        .iter()
        .map(|i| classify(&i.mnemonic, &i.operands))
        .collect();
    let single = |i: &Insn, c: Class| match c {
        Class::FpDivSqrt => 14,
        Class::Divide => M4_DIVIDE,
        Class::LoadStoreMultiple => 1 + list_words(&i.operands).div_ceil(2),
        Class::Branch if i.mnemonic.starts_with("pop") || i.mnemonic.starts_with("ldm") => {
            1 + list_words(&i.operands).div_ceil(2)
        }
        _ => 1,
    };
    let mut cycles = 0;
    let mut k = 0;
    while let (Some(a), Some(&ca)) = (insns.get(k), classes.get(k)) {
        if let (Some(b), Some(&cb)) = (insns.get(k + 1), classes.get(k + 1))
            && m7_pairs((a, ca), (b, cb))
        {
            cycles += 1;
            k += 2;
        } else {
            cycles += single(a, ca);
            k += 1;
        }
    }
    cycles
}

/// A translated block: its instructions, priced once.
#[derive(Clone, Debug)]
struct Tb {
    insns: Vec<Insn>,
    /// Cycles with no pipelining into its first instruction and no taken branch.
    cycles: u64,
    /// Cortex-M7 cycles of one pass ([`m7_block_cycles`]).
    m7_cycles: u64,
    /// Its first instruction is a single load or store.
    first_ls: bool,
    /// Its last instruction is a single load (a single load or store after it pipelines).
    last_ls: bool,
    /// Its last instruction is a branch.
    ends_in_branch: bool,
    /// The address after its last instruction.
    end: u32,
    /// Multiply-adds in it (`VMLA`-like count 1, `VMUL` counts 1: each product of a dense layer is one).
    products: u64,
}

impl Tb {
    fn new(insns: Vec<Insn>) -> Tb {
        let classes: Vec<Class> = insns
            .iter()
            .map(|i| classify(&i.mnemonic, &i.operands))
            .collect();
        let mut cycles = 0;
        let mut prev_load = false;
        for (i, c) in insns.iter().zip(&classes) {
            let ls = *c == Class::LoadStore;
            cycles += if ls && prev_load {
                1
            } else {
                m4_cycles(*c, &i.mnemonic, &i.operands)
            };
            prev_load = ls && is_load(&i.mnemonic);
        }
        let end = insns.last().map_or(0, |i| i.addr + i.size);
        Tb {
            cycles,
            m7_cycles: m7_block_cycles(&insns),
            first_ls: classes.first() == Some(&Class::LoadStore),
            last_ls: classes.last() == Some(&Class::LoadStore)
                && insns.last().is_some_and(|i| is_load(&i.mnemonic)),
            ends_in_branch: classes.last() == Some(&Class::Branch),
            end,
            products: classes
                .iter()
                .filter(|c| matches!(c, Class::FpMac | Class::FpMul))
                .count() as u64,
            insns,
        }
    }
}

/// The hottest block of a segment.
#[derive(Clone, Debug)]
pub struct HotBlock {
    /// Its instructions.
    pub insns: Vec<Insn>,
    /// Times it ran.
    pub runs: u64,
    /// Estimated Cortex-M4 cycles per run (with its taken branch and pipelining, averaged over its runs).
    pub cycles_per_run: f64,
    /// Floating-point products (`VMUL`, `VMLA`, …) per run.
    pub products: u64,
}

/// One kernel's share of the trace.
#[derive(Clone, Debug)]
pub struct Segment {
    /// Instructions executed.
    pub instructions: u64,
    /// Estimated Cortex-M4 cycles.
    pub cycles: u64,
    /// Estimated Cortex-M7 cycles ([`m7_block_cycles`] of every block run).
    pub m7_cycles: u64,
    /// Instructions per [`Class`].
    pub by_class: Vec<(Class, u64)>,
    /// The block that executed the most instructions.
    pub hottest: Option<HotBlock>,
}

/// Per-block tallies of one segment.
#[derive(Default)]
struct Tally {
    instructions: u64,
    cycles: u64,
    m7_cycles: u64,
    runs: HashMap<usize, (u64, u64)>,
}

/// Reads QEMU's `-d in_asm,exec,nochain` log and returns one [`Segment`] per pair of executions of the
/// block at `mark` (the marker function: odd executions open a segment, even ones close it).
pub fn analyse(log: impl BufRead, mark: u32) -> Result<Vec<Segment>> {
    let mut tbs: Vec<Tb> = Vec::new();
    // The latest translation of each guest address, and the blocks QEMU's host pointers stand for.
    let mut latest: HashMap<u32, usize> = HashMap::new();
    let mut by_host: HashMap<u64, usize> = HashMap::new();
    let mut pending: Option<Vec<Insn>> = None;
    let mut segments = Vec::new();
    let mut open: Option<Tally> = None;
    let mut prev: Option<usize> = None;
    // An execution is counted only once the next line shows it was not stopped before it ran: QEMU logs
    // `Trace` before a block and `Stopped execution of TB chain before` when its instruction budget ran out
    // first (the block then runs again, logged anew).
    let mut exec: Option<(usize, u32)> = None;
    for line in log.lines() {
        let line = line.context("cannot read QEMU's log")?;
        if line.starts_with("Stopped execution of TB chain before") {
            exec = None;
            continue;
        }
        if let Some((host, pc)) = parse_exec(&line) {
            // The block a host pointer stands for is fixed when its `Trace` line is read: a block
            // translated later at the same address (a shorter one after a stop) is another block.
            let id = match by_host.get(&host) {
                Some(&id)
                    if tbs.get(id).and_then(|t| t.insns.first()).map(|i| i.addr) == Some(pc) =>
                {
                    id
                }
                _ => {
                    let Some(&id) = latest.get(&pc) else {
                        bail!("QEMU executed a block at {pc:#010x} it never disassembled");
                    };
                    by_host.insert(host, id);
                    id
                }
            };
            if let Some((id, pc)) = exec.replace((id, pc)) {
                execute(&tbs, &mut segments, &mut open, &mut prev, mark, id, pc);
            }
            continue;
        }
        if line.starts_with("IN:") {
            pending = Some(Vec::new());
            continue;
        }
        if let Some(insns) = pending.as_mut() {
            if let Some(i) = parse_insn(&line) {
                insns.push(i);
                continue;
            }
            if let Some(insns) = pending.take()
                && let Some(first) = insns.first()
            {
                latest.insert(first.addr, tbs.len());
                tbs.push(Tb::new(insns));
            }
        }
    }
    if let Some((id, pc)) = exec.take() {
        execute(&tbs, &mut segments, &mut open, &mut prev, mark, id, pc);
    }
    if open.is_some() {
        bail!("the trace ends inside a profiled kernel");
    }
    Ok(segments)
}

/// One execution of block `id` at `pc`: opens or closes a segment at the marker, else adds the block's
/// instructions and cycles to the open segment.
fn execute(
    tbs: &[Tb],
    segments: &mut Vec<Segment>,
    open: &mut Option<Tally>,
    prev: &mut Option<usize>,
    mark: u32,
    id: usize,
    pc: u32,
) {
    if pc == mark {
        match open.take() {
            None => *open = Some(Tally::default()),
            Some(t) => segments.push(finish(t, tbs)),
        }
        *prev = None;
        return;
    }
    let before = prev.replace(id).and_then(|p| tbs.get(p).map(|tb| (p, tb)));
    let (Some(t), Some(tb)) = (open.as_mut(), tbs.get(id)) else {
        return;
    };
    let mut c = tb.cycles;
    if tb.first_ls && before.is_some_and(|(_, p)| p.last_ls) {
        c -= 1;
    }
    // The previous block's branch was taken if this block does not start where it ended.
    if let Some((p, ptb)) = before
        && ptb.ends_in_branch
        && ptb.end != pc
    {
        t.cycles += M4_BRANCH_REFILL;
        if let Some(r) = t.runs.get_mut(&p) {
            r.1 += M4_BRANCH_REFILL;
        }
    }
    t.instructions += tb.insns.len() as u64;
    t.cycles += c;
    t.m7_cycles += tb.m7_cycles;
    let r = t.runs.entry(id).or_default();
    r.0 += 1;
    r.1 += c;
}

fn finish(t: Tally, tbs: &[Tb]) -> Segment {
    let mut by_class: HashMap<Class, u64> = HashMap::new();
    for (&id, &(runs, _)) in &t.runs {
        if let Some(tb) = tbs.get(id) {
            for i in &tb.insns {
                *by_class
                    .entry(classify(&i.mnemonic, &i.operands))
                    .or_default() += runs;
            }
        }
    }
    let mut by_class: Vec<(Class, u64)> = by_class.into_iter().collect();
    by_class.sort();
    let hottest = t
        .runs
        .iter()
        .filter_map(|(&id, &(runs, cycles))| tbs.get(id).map(|tb| (tb, runs, cycles)))
        .max_by_key(|(tb, runs, _)| (tb.insns.len() as u64 * runs, tb.end))
        .map(|(tb, runs, cycles)| HotBlock {
            insns: tb.insns.clone(),
            runs,
            cycles_per_run: cycles as f64 / runs.max(1) as f64,
            products: tb.products,
        });
    Segment {
        instructions: t.instructions,
        cycles: t.cycles,
        m7_cycles: t.m7_cycles,
        by_class,
        hottest,
    }
}

/// `0x00000400:  f022 fd3e  bl       #0x22e80` → the instruction.
fn parse_insn(line: &str) -> Option<Insn> {
    let rest = line.strip_prefix("0x")?;
    let (addr, rest) = rest.split_once(':')?;
    let addr = u32::from_str_radix(addr, 16).ok()?;
    let mut tokens = rest.split_whitespace().peekable();
    let mut size = 0;
    while let Some(t) = tokens.peek() {
        if t.len() == 4 && t.chars().all(|c| c.is_ascii_hexdigit()) && size < 4 {
            size += 2;
            tokens.next();
        } else {
            break;
        }
    }
    let mnemonic = tokens.next()?.to_ascii_lowercase();
    let operands = tokens.collect::<Vec<_>>().join(" ");
    (size > 0).then_some(Insn {
        addr,
        size,
        mnemonic,
        operands,
    })
}

/// `Trace 0: 0x7f7c60000100 [00800408/00000400/00000110/ff020200] Reset` → (host pointer, guest pc).
fn parse_exec(line: &str) -> Option<(u64, u32)> {
    let rest = line.strip_prefix("Trace ")?;
    let (_, rest) = rest.split_once(": 0x")?;
    let (host, rest) = rest.split_once(' ')?;
    let host = u64::from_str_radix(host, 16).ok()?;
    let fields = rest.strip_prefix('[')?.split(']').next()?;
    let pc = fields.split('/').nth(1)?;
    Some((host, u32::from_str_radix(pc, 16).ok()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_and_m4_timings_follow_the_manual() {
        let c = |m: &str, o: &str| m4_cycles(classify(m, o), m, o);
        assert_eq!(c("vmla.f32", "s0, s1, s2"), 3);
        assert_eq!(c("vmul.f32", "s0, s1, s2"), 1);
        assert_eq!(c("vadd.f32", "s0, s1, s2"), 1);
        assert_eq!(c("vldr", "s0, [r0, #4]"), 2);
        assert_eq!(c("ldr.w", "r0, [r1]"), 2);
        assert_eq!(c("push", "{r4, r5, r6, r7, lr}"), 6);
        assert_eq!(c("ldrd", "r6, r4, [r10, #4]"), 3);
        assert_eq!(c("vpush", "{d8, d9, d10}"), 7);
        assert_eq!(c("vldmia", "r0!, {s16-s23}"), 9);
        assert_eq!(c("vdiv.f32", "s0, s1, s2"), 14);
        assert_eq!(c("mla", "r0, r1, r2, r3"), 2);
        assert_eq!(c("smlad", "r0, r1, r2, r3"), 1);
        assert_eq!(classify("bne", "#0x40a"), Class::Branch);
        assert_eq!(classify("bne.w", "#0x40a"), Class::Branch);
        assert_eq!(classify("bic", "r9, r4, #63"), Class::Alu);
        assert_eq!(classify("bfc", "r0, #0, #4"), Class::Alu);
        assert_eq!(classify("pop", "{r4, pc}"), Class::Branch);
        assert_eq!(c("pop", "{r4, r5, r6, r7, pc}"), 6);
        assert_eq!(c("ldr", "pc, [sp], #4"), 2);
        assert_eq!(c("tbb", "[pc, r0]"), 2);
        assert_eq!(classify("bxeq", "lr"), Class::Branch);
        assert_eq!(classify("bleq", "#0x100"), Class::Branch);
        assert_eq!(classify("ldr", "pc, [sp], #4"), Class::Branch);
        assert_eq!(classify("movhs", "r0, #32"), Class::Alu);
        assert_eq!(
            classify("ldrd", "r6, r4, [r10, #4]"),
            Class::LoadStoreMultiple
        );
    }

    fn insn(m: &str, o: &str) -> Insn {
        Insn {
            addr: 0,
            size: 2,
            mnemonic: m.into(),
            operands: o.into(),
        }
    }

    #[test]
    fn the_m7_model_pairs_independent_memory_and_arithmetic() {
        // A load with an independent multiply: one cycle; a load feeding the multiply: two.
        let free = [insn("vldr", "s0, [r0]"), insn("vmul.f32", "s2, s4, s6")];
        let dep = [insn("vldr", "s0, [r0]"), insn("vmul.f32", "s2, s0, s6")];
        assert_eq!(m7_block_cycles(&free), 1);
        assert_eq!(m7_block_cycles(&dep), 2);
        // Two loads, two floating-point operations: never paired.
        let loads = [insn("vldr", "s0, [r0]"), insn("ldr", "r1, [r2]")];
        let fps = [
            insn("vmul.f32", "s0, s1, s2"),
            insn("vadd.f32", "s4, s5, s6"),
        ];
        assert_eq!(m7_block_cycles(&loads), 2);
        assert_eq!(m7_block_cycles(&fps), 2);
        // A double register counts as its halves: d1 is s2 and s3.
        let d = [insn("vldr", "d1, [r0]"), insn("vadd.f32", "s4, s3, s6")];
        assert_eq!(m7_block_cycles(&d), 2);
        // The integer ALUs pair; a divide does not.
        assert_eq!(
            m7_block_cycles(&[insn("adds", "r0, #1"), insn("subs", "r1, #1")]),
            1
        );
        assert_eq!(m7_block_cycles(&[insn("vdiv.f32", "s0, s1, s2")]), 14);
    }

    #[test]
    fn a_loop_is_cut_at_the_marks_and_priced_per_pass() {
        // A loop block of 2 loads, a multiply, a multiply-accumulate and a branch back, run 3 times between
        // two marks, then the fall-through block.
        let log = "\
----------------
IN: mark
0x00000100:  4770       bx       lr

Trace 0: 0x7f0000000010 [00000000/00000100/00000110/ff020200] mark
----------------
IN: kernel
0x00000200:  ed90 0a00  vldr     s0, [r0]
0x00000204:  ed91 1a00  vldr     s2, [r1]
0x00000208:  ee20 0a01  vmul.f32 s0, s0, s2
0x0000020c:  ee01 2a01  vmla.f32 s4, s2, s2
0x00000210:  d1f6       bne      #0x200

Trace 0: 0x7f0000000020 [00000000/00000200/00000110/ff020200] kernel
Trace 0: 0x7f0000000020 [00000000/00000200/00000110/ff020200] kernel
Trace 0: 0x7f0000000020 [00000000/00000200/00000110/ff020200] kernel
----------------
IN: kernel
0x00000212:  3001       adds     r0, #1

Trace 0: 0x7f0000000030 [00000000/00000212/00000110/ff020200] kernel
Trace 0: 0x7f0000000010 [00000000/00000100/00000110/ff020200] mark
";
        let segs = analyse(log.as_bytes(), 0x100).unwrap();
        assert_eq!(segs.len(), 1);
        let s = &segs[0];
        assert_eq!(s.instructions, 3 * 5 + 1);
        // Per pass: vldr 2 + vldr 1 (pipelined) + vmul 1 + vmla 3 + bne 1 = 8, and the refill of the two
        // taken branches back; the last pass falls through; then adds 1.
        assert_eq!(s.cycles, 3 * 8 + 2 * M4_BRANCH_REFILL + 1);
        let hot = s.hottest.as_ref().unwrap();
        assert_eq!((hot.runs, hot.products, hot.insns.len()), (3, 2, 5));
        assert!((hot.cycles_per_run - (3.0 * 8.0 + 4.0) / 3.0).abs() < 1e-9);
        assert!(s.by_class.contains(&(Class::LoadStore, 6)));
        assert!(
            analyse(
                log.replace("IN: kernel\n0x00000212", "IN: x\n0x00000999")
                    .as_bytes(),
                0x100
            )
            .is_err()
        );
    }
}
