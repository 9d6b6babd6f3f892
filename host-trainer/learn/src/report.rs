//! SVG plots of results (plotters, SVG backend): the calibration curve of a meta-test, a 1-D posterior's
//! predictive distribution with its data, and the return curves of an experiment (Fig. 2 of the PACOH-RL paper). Written atomically, like every other output.

use std::path::Path;

use anyhow::{Result, anyhow, bail};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::bayes::bnn::Posterior;
use crate::bayes::metrics::LEVELS;
use crate::data::Task;
use pacoh_core::files::write_atomically;

const SIZE: (u32, u32) = (640, 480);

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("cannot draw the plot: {e:?}")
}

/// The chart every plot draws on: an SVG canvas, a title, axes over `xr × yr` with their descriptions.
type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draws one plot with `draw` on a titled, meshed chart and writes it to `path` (atomically).
fn render(
    path: &Path,
    title: &str,
    (xr, yr): (std::ops::Range<f64>, std::ops::Range<f64>),
    (x_desc, y_desc): (&str, &str),
    draw: impl FnOnce(&mut Chart<'_, '_>) -> Result<()>,
) -> Result<()> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(xr, yr)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .draw()
            .map_err(plot_err)?;
        draw(&mut chart)?;
        chart
            .configure_series_labels()
            .background_style(WHITE)
            .border_style(BLACK)
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    Ok(write_atomically(path, svg.as_bytes())?)
}

/// The calibration curve: the fraction of targets whose predictive CDF value is ≤ q against q, with the
/// diagonal a calibrated model follows.
pub fn calibration_svg(
    path: &Path,
    levels: &[f64; LEVELS],
    coverage: &[f64; LEVELS],
    title: &str,
) -> Result<()> {
    let pts: Vec<(f64, f64)> = levels
        .iter()
        .copied()
        .zip(coverage.iter().copied())
        .collect();
    render(
        path,
        title,
        (0.0..1.0, 0.0..1.0),
        ("level q", "fraction of targets with CDF ≤ q"),
        |chart| {
            chart
                .draw_series(LineSeries::new([(0.0, 0.0), (1.0, 1.0)], BLACK.mix(0.4)))
                .map_err(plot_err)?
                .label("calibrated")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.4)));
            chart
                .draw_series(LineSeries::new(pts.clone(), BLUE.stroke_width(2)))
                .map_err(plot_err)?
                .label("model")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, BLUE.filled())))
                .map_err(plot_err)?;
            Ok(())
        },
    )
}

/// A 1-D posterior's predictive distribution over the range of the points: the mixture mean, ±2 of its
/// std (epistemic and likelihood together), each particle's mean, the query points and the context points.
pub fn predictions_svg(
    path: &Path,
    post: &Posterior,
    query: &Task,
    context: Option<&Task>,
    title: &str,
) -> Result<()> {
    if post.shape.input_dim != 1 || post.shape.output_dim != 1 {
        bail!("prediction plots are drawn for models with one input and one output");
    }
    let xs: Vec<f32> = query
        .x
        .iter()
        .chain(context.map_or(&[][..], |c| &c.x[..]))
        .copied()
        .collect();
    let ys: Vec<f32> = query
        .y
        .iter()
        .chain(context.map_or(&[][..], |c| &c.y[..]))
        .copied()
        .collect();
    let (lo, hi) = xs
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    let grid: Vec<f32> = (0..200)
        .map(|i| lo + (hi - lo) * i as f32 / 199.0)
        .collect();
    let pred = post.predict(&grid);
    let np = pred.means.len() as f64;
    let stats: Vec<(f64, f64, f64)> = (0..grid.len())
        .map(|i| {
            let m = pred.means.iter().map(|p| f64::from(p[(0, i)])).sum::<f64>() / np;
            let second = pred
                .means
                .iter()
                .zip(&pred.stds)
                .map(|(p, s)| f64::from(p[(0, i)]).powi(2) + f64::from(s[0]).powi(2))
                .sum::<f64>()
                / np;
            let sd = (second - m * m).max(0.0).sqrt();
            (f64::from(grid[i]), m, sd)
        })
        .collect();
    let (ymin, ymax) = stats
        .iter()
        .map(|&(_, m, s)| (m - 2.0 * s, m + 2.0 * s))
        .chain(ys.iter().map(|&y| (f64::from(y), f64::from(y))))
        .fold((f64::MAX, f64::MIN), |(a, b), (l, h)| (a.min(l), b.max(h)));
    let pad = 0.05 * (ymax - ymin).max(1e-6);
    let ranges = (f64::from(lo)..f64::from(hi), (ymin - pad)..(ymax + pad));
    render(path, title, ranges, ("x", "y"), |chart| {
        let band: Vec<(f64, f64)> = stats
            .iter()
            .map(|&(x, m, s)| (x, m + 2.0 * s))
            .chain(stats.iter().rev().map(|&(x, m, s)| (x, m - 2.0 * s)))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(band, BLUE.mix(0.15))))
            .map_err(plot_err)?
            .label("mean ± 2 std")
            .legend(|(x, y)| {
                Rectangle::new([(x, y - 5), (x + 20, y + 5)], BLUE.mix(0.15).filled())
            });
        for p in &pred.means {
            let line: Vec<(f64, f64)> = grid
                .iter()
                .enumerate()
                .map(|(i, &x)| (f64::from(x), f64::from(p[(0, i)])))
                .collect();
            chart
                .draw_series(LineSeries::new(line, GREEN.mix(0.35)))
                .map_err(plot_err)?;
        }
        chart
            .draw_series(LineSeries::new(
                stats.iter().map(|&(x, m, _)| (x, m)),
                BLUE.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label("predictive mean")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart
            .draw_series(query.x.iter().zip(&query.y).map(|(&x, &y)| {
                Circle::new((f64::from(x), f64::from(y)), 2, BLACK.mix(0.5).filled())
            }))
            .map_err(plot_err)?
            .label("query points")
            .legend(|(x, y)| Circle::new((x + 10, y), 3, BLACK.mix(0.5).filled()));
        if let Some(c) = context {
            chart
                .draw_series(c.x.iter().zip(&c.y).map(|(&x, &y)| {
                    Cross::new((f64::from(x), f64::from(y)), 6, RED.stroke_width(2))
                }))
                .map_err(plot_err)?
                .label("context points")
                .legend(|(x, y)| Cross::new((x + 10, y), 6, RED.stroke_width(2)));
        }
        Ok(())
    })
}

/// One agent's curve: its name and `(episode, mean, std)` points.
pub type Curve = (String, Vec<(usize, f64, f64)>);

/// Return per episode, one line per agent with a ±std band (Fig. 2 of the PACOH-RL paper).
pub fn returns_svg(path: &Path, curves: &[Curve], title: &str) -> Result<()> {
    lines_svg(path, curves, title, ("episode", "return"))
}

/// Curves over a step axis (`(step, value, band)` points, the band drawn as value ± band), one line each
/// with its band, axes labelled `(x, y)`; the paper's agents in fixed colours.
pub fn lines_svg(path: &Path, curves: &[Curve], title: &str, labels: (&str, &str)) -> Result<()> {
    let pts = curves.iter().flat_map(|(_, c)| c.iter());
    let (mut lo, mut hi, mut last) = (f64::MAX, f64::MIN, 1usize);
    for &(k, m, s) in pts {
        lo = lo.min(m - s);
        hi = hi.max(m + s);
        last = last.max(k);
    }
    if lo > hi {
        bail!("no episode to plot");
    }
    let pad = 0.05 * (hi - lo).max(1e-6);
    let ranges = (1.0..(last as f64).max(2.0), (lo - pad)..(hi + pad));
    render(path, title, ranges, labels, |chart| {
        for (i, (name, c)) in curves.iter().enumerate() {
            // The paper's agents in fixed colours (the oracle black), anything else from a palette.
            let color = match name.as_str() {
                "pacoh-rl" => RED.to_rgba(),
                "pacoh-rl-greedy" => MAGENTA.to_rgba(),
                "hucrl" => BLUE.to_rgba(),
                "pets-ds" => GREEN.to_rgba(),
                "oracle" => BLACK.to_rgba(),
                _ => Palette99::pick(i).to_rgba(),
            };
            let band: Vec<(f64, f64)> = c
                .iter()
                .map(|&(k, m, s)| (k as f64, m + s))
                .chain(c.iter().rev().map(|&(k, m, s)| (k as f64, m - s)))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(band, color.mix(0.15))))
                .map_err(plot_err)?;
            chart
                .draw_series(LineSeries::new(
                    c.iter().map(|&(k, m, _)| (k as f64, m)),
                    color.stroke_width(2),
                ))
                .map_err(plot_err)?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        Ok(())
    })
}
