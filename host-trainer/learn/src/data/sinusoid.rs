//! The PACOH paper's sinusoid benchmark: `f(x) = slope·x + A·sin(1.5·(x − x_shift)) + y_shift` with
//! `A ~ U(0.7, 1.3)`, `x_shift ~ N(0, 0.1²)`, `y_shift ~ N(5, 0.1²)`, `slope ~ N(0.5, 0.2²)`,
//! `x ~ U(−5, 5)` and observation noise `N(0, 0.1²)`.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, Uniform};

use pacoh_core::files::write_atomically;

/// How many tasks and points to draw.
#[derive(Clone, Copy, Debug)]
pub struct SinusoidSpec {
    /// Meta-training tasks.
    pub train_tasks: usize,
    /// Points per meta-training task.
    pub train_points: usize,
    /// Meta-test tasks.
    pub test_tasks: usize,
    /// Context points per meta-test task.
    pub context_points: usize,
    /// Query points per meta-test task.
    pub query_points: usize,
}

impl Default for SinusoidSpec {
    fn default() -> Self {
        Self {
            train_tasks: 20,
            train_points: 5,
            test_tasks: 100,
            context_points: 5,
            query_points: 100,
        }
    }
}

/// One task's parameters.
#[derive(Clone, Copy, Debug)]
pub struct SinusoidTask {
    /// Amplitude A.
    pub amplitude: f64,
    /// Phase shift.
    pub x_shift: f64,
    /// Offset.
    pub y_shift: f64,
    /// Linear trend.
    pub slope: f64,
}

impl SinusoidTask {
    /// Draws a task.
    pub fn draw<R: Rng>(rng: &mut R) -> Self {
        let n = |m: f64, s: f64, r: &mut R| Normal::new(m, s).map(|d| d.sample(r)).unwrap_or(m);
        let amplitude = rng.random_range(0.7..1.3);
        let x_shift = n(0.0, 0.1, rng);
        let y_shift = n(5.0, 0.1, rng);
        let slope = n(0.5, 0.2, rng);
        Self {
            amplitude,
            x_shift,
            y_shift,
            slope,
        }
    }

    /// The noise-free function.
    pub fn f(&self, x: f64) -> f64 {
        self.slope * x + self.amplitude * (1.5 * (x - self.x_shift)).sin() + self.y_shift
    }

    /// `n` noisy points `(x, y)`.
    pub fn points<R: Rng>(&self, n: usize, rng: &mut R) -> Vec<(f64, f64)> {
        let ux = Uniform::new(-5.0, 5.0).ok();
        (0..n)
            .map(|_| {
                let x = ux.map(|u| u.sample(rng)).unwrap_or(0.0);
                let e: f64 = rng.sample(rand_distr::StandardNormal);
                (x, self.f(x) + 0.1 * e)
            })
            .collect()
    }
}

fn csv(rows: &[(usize, Vec<(f64, f64)>)]) -> String {
    let mut s = String::from("task,x,y\n");
    for (t, pts) in rows {
        for (x, y) in pts {
            let _ = writeln!(s, "{t},{x},{y}");
        }
    }
    s
}

fn params_csv(tasks: &[SinusoidTask]) -> String {
    let mut s = String::from("task,amplitude,freq,x_shift,y_shift,slope\n");
    for (i, t) in tasks.iter().enumerate() {
        let _ = writeln!(
            s,
            "{i},{},1.5,{},{},{}",
            t.amplitude, t.x_shift, t.y_shift, t.slope
        );
    }
    s
}

/// At most this many points in one generated file (about 4 GB of CSV).
pub const MAX_POINTS: usize = 100_000_000;

impl SinusoidSpec {
    /// Checks the counts before anything is drawn: every count at least 1, every file at most
    /// [`MAX_POINTS`] points.
    pub fn check(&self) -> Result<()> {
        let counts = [
            self.train_tasks,
            self.train_points,
            self.test_tasks,
            self.context_points,
            self.query_points,
        ];
        if counts.contains(&0) {
            bail!("every task and point count must be at least 1");
        }
        for (tasks, points, what) in [
            (self.train_tasks, self.train_points, "meta-training"),
            (self.test_tasks, self.context_points, "context"),
            (self.test_tasks, self.query_points, "query"),
        ] {
            if tasks.checked_mul(points).is_none_or(|n| n > MAX_POINTS) {
                bail!(
                    "{tasks} tasks × {points} {what} points: at most {MAX_POINTS} points per file"
                );
            }
        }
        Ok(())
    }
}

/// The files [`generate`] writes.
pub const FILES: [&str; 5] = [
    "meta_train.csv",
    "meta_test_context.csv",
    "meta_test_query.csv",
    "task_params_meta_train.csv",
    "task_params_meta_test.csv",
];

/// Writes `meta_train.csv`, `meta_test_context.csv`, `meta_test_query.csv` and the tasks' parameters
/// (`task_params_meta_train.csv`, `task_params_meta_test.csv`) into `dir` (created if needed); returns the
/// files written. The same seed gives the same files.
pub fn generate(dir: &Path, spec: &SinusoidSpec, seed: u64) -> Result<Vec<String>> {
    spec.check()?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let train: Vec<SinusoidTask> = (0..spec.train_tasks)
        .map(|_| SinusoidTask::draw(&mut rng))
        .collect();
    let train_rows: Vec<_> = train
        .iter()
        .enumerate()
        .map(|(i, t)| (i, t.points(spec.train_points, &mut rng)))
        .collect();
    let test: Vec<SinusoidTask> = (0..spec.test_tasks)
        .map(|_| SinusoidTask::draw(&mut rng))
        .collect();
    let mut ctx = Vec::new();
    let mut qry = Vec::new();
    for (i, t) in test.iter().enumerate() {
        ctx.push((i, t.points(spec.context_points, &mut rng)));
        qry.push((i, t.points(spec.query_points, &mut rng)));
    }
    let texts = [
        csv(&train_rows),
        csv(&ctx),
        csv(&qry),
        params_csv(&train),
        params_csv(&test),
    ];
    let mut written = Vec::new();
    for (name, text) in FILES.into_iter().zip(texts) {
        write_atomically(&dir.join(name), text.as_bytes())?;
        written.push(name.to_string());
    }
    Ok(written)
}
