//! `pacoh status`, `pacoh flash` and `pacoh pull-logs`: the host's side of the serial link to the car
//! ([`pacoh_core::link::client`] over a Unix socket — `firmware-sim serve`, QEMU — or the car's serial device).
//!
//! - `flash` validates the image on the host first, sends it in chunks into the car's inactive slot,
//!   commits and activates it, and checks from the car's status that the active slot now holds exactly
//!   these bytes (CRC). An interrupted flash leaves the previous image running.
//! - `pull-logs` fetches every record the car holds (or from `--from`), writes the log file atomically (synced
//!   to disk; an existing file is never replaced without `--force`), and only then lets the car free those
//!   records (unless `--keep`). Gaps inside the pulled range are counted, reported and stored in the file;
//!   records the car dropped to overflow before the pull are reported from its drop counter. Nothing is dropped
//!   or repeated silently.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use pacoh_core::ModelImage;
use pacoh_core::image::format::IMAGE_CRC;
use pacoh_core::link::client::{Link, Stream, open_port};
use pacoh_core::link::logfile::{LogHeader, write_log};
use pacoh_core::link::protocol::Status;

/// Where the car is.
#[derive(Debug, Args)]
pub struct PortArgs {
    /// The car's serial port: a Unix socket (`firmware-sim serve --port`, QEMU's UART) or a serial device
    /// (configure it raw first, e.g. `stty -F /dev/ttyUSB0 raw 115200 min 0 time 1`).
    #[arg(long)]
    pub port: PathBuf,
    /// Seconds to wait for each answer before resending.
    #[arg(long, default_value_t = 0.5)]
    pub timeout: f64,
    /// Resends before giving up.
    #[arg(long, default_value_t = 5)]
    pub retries: u32,
}

/// `pacoh status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// The port.
    #[command(flatten)]
    pub port: PortArgs,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `pacoh flash`.
#[derive(Debug, Args)]
pub struct FlashArgs {
    /// The port.
    #[command(flatten)]
    pub port: PortArgs,
    /// The model image (`pacoh build-image`).
    pub image: PathBuf,
}

/// `pacoh pull-logs`.
#[derive(Debug, Args)]
pub struct PullLogsArgs {
    /// The port.
    #[command(flatten)]
    pub port: PortArgs,
    /// Output log file (`.pcohlog`; `pacoh meta-train --data` reads it).
    #[arg(long)]
    pub out: PathBuf,
    /// Task label stored in the file (the car's setting, e.g. `slick-grippy-200g-fast`); default: the
    /// output file's stem.
    #[arg(long)]
    pub task: Option<String>,
    /// Plant name stored in the file.
    #[arg(long, default_value = "car")]
    pub plant: String,
    /// First sequence number to pull (default: the oldest record the car holds).
    #[arg(long)]
    pub from: Option<u32>,
    /// Leave the records on the car after writing the file.
    #[arg(long)]
    pub keep: bool,
    /// Replace `--out` if it exists (by default an existing log file is never overwritten: the car may
    /// already have freed its records).
    #[arg(long)]
    pub force: bool,
}

/// Exploration policies the car runs.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum PolicyArg {
    /// Colored-noise exploration (`--noise-beta`, `--noise-scale`).
    Random,
    /// All actions zero.
    Zero,
    /// The fixed sinusoidal excitation.
    Scripted,
}

/// `pacoh episode`.
#[derive(Debug, Args)]
pub struct EpisodeArgs {
    /// The port.
    #[command(flatten)]
    pub port: PortArgs,
    /// Policy the car runs.
    #[arg(long, value_enum, default_value = "random")]
    pub policy: PolicyArg,
    /// Power-law exponent of the random policy's noise.
    #[arg(long, default_value_t = 2.0)]
    pub noise_beta: f32,
    /// Std of the random policy's noise before clipping.
    #[arg(long, default_value_t = 0.5)]
    pub noise_scale: f32,
    /// Seed of the policy's randomness.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Step limit.
    #[arg(long, default_value_t = 200)]
    pub steps: u32,
    /// Stop the running episode instead of starting one.
    #[arg(long, conflicts_with_all = ["policy", "seed", "steps"])]
    pub stop: bool,
    /// Return at once instead of waiting for the episode to end.
    #[arg(long)]
    pub no_wait: bool,
}

/// `pacoh episode`: start (and wait for) or stop an episode on the car.
pub fn episode(a: &EpisodeArgs) -> Result<()> {
    use pacoh_core::link::protocol::{PolicyKind, Request};
    let mut link = connect(&a.port)?;
    if a.stop {
        link.call(&Request::StopEpisode)?;
        println!("episode stopped");
        return Ok(());
    }
    if !(a.noise_beta.is_finite() && a.noise_scale.is_finite() && a.noise_scale >= 0.0) {
        bail!("--noise-beta must be finite and --noise-scale finite and ≥ 0");
    }
    let policy = match a.policy {
        PolicyArg::Random => PolicyKind::Random {
            beta: a.noise_beta,
            scale: a.noise_scale,
        },
        PolicyArg::Zero => PolicyKind::Zero,
        PolicyArg::Scripted => PolicyKind::Scripted,
    };
    link.call(&Request::StartEpisode {
        policy,
        seed: a.seed,
        max_steps: a.steps,
    })?;
    let mut s = link.status()?;
    while !a.no_wait && s.running {
        std::thread::sleep(std::time::Duration::from_millis(20));
        s = link.status()?;
    }
    println!(
        "episode {} {} after {} steps; log holds records {}..{}",
        s.episode,
        if s.running { "running" } else { "ended" },
        s.step,
        s.log_oldest,
        s.log_next
    );
    Ok(())
}

fn connect(p: &PortArgs) -> Result<Link<Box<dyn Stream>>> {
    if !(p.timeout.is_finite() && p.timeout > 0.0 && p.timeout <= 3600.0) {
        bail!("--timeout must be a number of seconds in (0, 3600]");
    }
    let stream = open_port(&p.port).with_context(|| format!("cannot open {}", p.port.display()))?;
    // A per-session first sequence number, so that the car never takes this session's first request for
    // a resend of an earlier session's last one.
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let mut mix =
        pacoh_core::control::rng::SplitMix64::new(now ^ (u64::from(std::process::id()) << 32));
    let mut link = Link::new(stream, mix.next_u64() as u32);
    link.timeout = std::time::Duration::from_secs_f64(p.timeout);
    link.retries = p.retries;
    Ok(link)
}

/// The status as text lines.
pub fn status_text(s: &Status) -> String {
    let slot = |i: usize| {
        let st = &s.slots[i];
        if st.valid {
            format!(
                "{} bytes, CRC {:#010x}, generation {}",
                st.len, st.crc, st.generation
            )
        } else {
            "empty or invalid".into()
        }
    };
    format!(
        "plant: observation {} values, action {} values, control period {} µs\n\
         episode: {} ({}), step {}\n\
         log: records {}..{} held ({} of {} capacity), {} lost to overflow\n\
         model: active slot {}\n  slot A: {}\n  slot B: {}\n  slot capacity {} bytes",
        s.obs_dim,
        s.action_dim,
        s.control_period_us,
        s.episode,
        if s.running { "running" } else { "idle" },
        s.step,
        s.log_oldest,
        s.log_next,
        s.log_next.saturating_sub(s.log_oldest),
        s.log_capacity,
        s.log_dropped,
        s.active_slot
            .map_or("none".to_string(), |i| ["A", "B"][usize::from(i) & 1]
                .into()),
        slot(0),
        slot(1),
        s.slot_capacity
    )
}

/// `pacoh status`.
pub fn status(a: &StatusArgs) -> Result<()> {
    let mut link = connect(&a.port)?;
    let s = link.status()?;
    if a.json {
        let slots: Vec<_> = s
            .slots
            .iter()
            .map(|st| {
                serde_json::json!({"valid": st.valid, "generation": st.generation, "len": st.len, "crc": st.crc})
            })
            .collect();
        let v = serde_json::json!({
            "obs_dim": s.obs_dim, "action_dim": s.action_dim, "control_period_us": s.control_period_us,
            "running": s.running, "episode": s.episode, "step": s.step,
            "log_oldest": s.log_oldest, "log_next": s.log_next, "log_dropped": s.log_dropped,
            "log_capacity": s.log_capacity, "active_slot": s.active_slot, "slots": slots,
            "slot_capacity": s.slot_capacity,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("{}", status_text(&s));
    }
    Ok(())
}

/// `pacoh flash`.
pub fn flash(a: &FlashArgs) -> Result<()> {
    let bytes = pacoh_core::files::read_file(&a.image)?;
    let image = ModelImage::parse(&bytes)
        .with_context(|| format!("{} is not a valid model image", a.image.display()))?;
    let arch = image.arch().to_string();
    let mut link = connect(&a.port)?;
    let bar = ProgressBar::new(bytes.len() as u64).with_style(
        ProgressStyle::with_template("flashing {bar:30} {bytes}/{total_bytes} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let r = link.flash(&bytes, |done, _| bar.set_position(done as u64));
    bar.finish_and_clear();
    r.with_context(|| {
        format!(
            "flashing {} failed (the previous image stays active)",
            a.image.display()
        )
    })?;
    let s = link.status()?;
    let crc = IMAGE_CRC.checksum(&bytes[..bytes.len() - 4]);
    let active = s
        .active_slot
        .and_then(|i| s.slots.get(usize::from(i)))
        .filter(|st| st.valid && st.crc == crc && st.len as usize == bytes.len());
    let Some(st) = active else {
        bail!(
            "the car did not activate the image (status: active slot {:?})",
            s.active_slot
        );
    };
    println!(
        "flashed {} ({} bytes, {arch}): active in slot {}, generation {}, CRC {:#010x}{}",
        a.image.display(),
        bytes.len(),
        ["A", "B"][usize::from(s.active_slot.unwrap_or(0)) & 1],
        st.generation,
        st.crc,
        if link.stats.resends > 0 {
            format!(" ({} resends)", link.stats.resends)
        } else {
            String::new()
        }
    );
    Ok(())
}

/// `pacoh pull-logs`.
pub fn pull_logs(a: &PullLogsArgs) -> Result<()> {
    let task = match &a.task {
        Some(t) => t.clone(),
        None => a
            .out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .context("--out has no file name")?,
    };
    pacoh_core::files::OutputRule::new::<&std::path::Path>([], a.force).file(&a.out)?;
    let mut link = connect(&a.port)?;
    let s = link.status()?;
    let from = a.from.unwrap_or(s.log_oldest);
    let pulled = link.pull_logs(from)?;
    if pulled.records.is_empty() {
        bail!(
            "the car holds no records from sequence number {from} on (it holds {}..{})",
            s.log_oldest,
            s.log_next
        );
    }
    let header = LogHeader {
        plant: heapless::String::try_from(a.plant.as_str())
            .map_err(|_| anyhow::anyhow!("--plant too long"))?,
        task: heapless::String::try_from(task.as_str())
            .map_err(|_| anyhow::anyhow!("task name '{task}' too long (48 bytes at most)"))?,
        obs_dim: s.obs_dim,
        action_dim: s.action_dim,
        dt: s.control_period_us as f32 * 1e-6,
    };
    let mut buf = Vec::new();
    write_log(&mut buf, &header, &pulled.records)?;
    pacoh_core::files::write_atomically(&a.out, &buf)?;
    if !a.keep {
        // The file is saved: a failure now loses nothing, and the user must know the records are still
        // on the car.
        link.release_logs(pulled.next_seq).with_context(|| {
            format!(
                "saved {} records ({}..{}) to {}, but could not free them on the car: they are still there \
                 (pull again with --from {} or --keep)",
                pulled.records.len(),
                pulled.records[0].seq,
                pulled.next_seq,
                a.out.display(),
                pulled.next_seq
            )
        })?;
    }
    let episodes: std::collections::BTreeSet<u32> =
        pulled.records.iter().map(|r| r.episode).collect();
    println!(
        "wrote {}: {} transitions (sequence numbers {}..{}), {} episodes, task {task}{}",
        a.out.display(),
        pulled.records.len(),
        pulled.records[0].seq,
        pulled.next_seq,
        episodes.len(),
        if a.keep {
            ", kept on the car"
        } else {
            ", released on the car"
        }
    );
    if pulled.missing > 0 {
        eprintln!(
            "warning: {} records from sequence number {from} on were lost on the car (log overflow) before \
             they could be pulled",
            pulled.missing
        );
    }
    if s.log_dropped > 0 {
        eprintln!(
            "warning: the car has dropped {} records to log overflow since it booted (it holds {} at most): \
             pull more often",
            s.log_dropped, s.log_capacity
        );
    }
    Ok(())
}
