//! Progress of a long experiment on the terminal: one bar for the whole run (episodes), one for the current
//! episode (its steps, or a SAC agent's gradient steps before it).

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

/// The two bars.
pub struct Progress {
    multi: MultiProgress,
    /// The whole run, in episodes.
    pub run: ProgressBar,
    /// The current episode.
    pub episode: ProgressBar,
}

impl Progress {
    /// Bars for a run of `episodes` episodes in all.
    pub fn new(episodes: u64) -> Self {
        Self::counting(episodes, "episodes")
    }

    /// Bars for a run of `total` units of `unit` (the first bar's), e.g. jobs.
    pub fn counting(total: u64, unit: &str) -> Self {
        let style = |t: &str| {
            ProgressStyle::with_template(t).unwrap_or_else(|_| ProgressStyle::default_bar())
        };
        let multi = MultiProgress::new();
        let run = multi.add(ProgressBar::new(total).with_style(style(&format!(
            "{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit}, eta {{eta}} {{msg}}"
        ))));
        let episode = multi
            .add(ProgressBar::new(0).with_style(style("         [{bar:30}] {pos}/{len} {msg}")));
        Self {
            multi,
            run,
            episode,
        }
    }

    /// The current episode's bar restarts: `len` units of `what`.
    pub fn start(&self, what: String, len: usize) {
        self.episode.reset();
        self.episode.set_length(len as u64);
        self.episode.set_message(what);
    }

    /// One unit of the current episode done.
    pub fn tick(&self) {
        self.episode.inc(1);
    }

    /// Prints `line` above the bars.
    pub fn println(&self, line: &str) {
        self.multi.suspend(|| eprintln!("{line}"));
    }

    /// Removes both bars.
    pub fn finish(&self) {
        self.episode.finish_and_clear();
        self.run.finish_and_clear();
    }
}
