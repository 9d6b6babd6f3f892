//! Host timing of the car ensemble forward (`cargo bench -p pacoh-core`), the same code the firmware runs,
//! against a naive baseline measured in the same run: row-by-row dot products over row-major weights with
//! bounds-checked indexing (what a straightforward port would write).
#![allow(missing_docs)] // criterion's macros generate undocumented items

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pacoh_core::device::presets::{Car2x32, Car2x64, PRESETS};
use pacoh_core::model::mlp::weight_index;
use pacoh_core::{Activation, EnsembleScratch, ImageContents, ModelImage, NormStats, Prediction};

fn image_bytes(width: u16) -> Vec<u8> {
    let preset = PRESETS.iter().find(|p| p.width == width).unwrap();
    let arch = preset.arch(Activation::Relu);
    let n = usize::from(arch.particles) * arch.params_per_particle();
    let w: Vec<f32> = (0..n)
        .map(|i| ((i * 7919 % 1000) as f32 - 500.0) / 5000.0)
        .collect();
    let norm = NormStats::identity(8, 6);
    let c = ImageContents {
        arch: &arch,
        norm: &norm,
        weights: &w,
        aleatoric_std: None,
        actor: None,
        grbal: None,
        quant: None,
        target: None,
    };
    let mut buf = vec![0u8; c.encoded_len().unwrap()];
    c.encode(&mut buf).unwrap();
    buf
}

/// One layer of the baseline: row-major weights, biases, fan-in, fan-out.
type NaiveLayer = (Vec<f32>, Vec<f32>, usize, usize);

/// Naive ensemble forward over row-major copies of the weights.
struct Naive {
    layers: Vec<Vec<NaiveLayer>>,
}

impl Naive {
    fn new(img: &ModelImage<'_>) -> Self {
        let a = img.arch();
        let w = usize::from(a.width);
        let sizes = [(8, w), (w, w), (w, 6)];
        let all: Vec<f32> = img.ensemble_weights().iter().collect();
        let mut off = 0;
        let layers = (0..a.particles)
            .map(|_| {
                sizes
                    .iter()
                    .map(|&(fi, fo)| {
                        let mut rm = vec![0.0; fi * fo];
                        for r in 0..fo {
                            for c in 0..fi {
                                rm[r * fi + c] = all[off + weight_index(fi, fo, r, c)];
                            }
                        }
                        let b = all[off + fi * fo..off + fi * fo + fo].to_vec();
                        off += fi * fo + fo;
                        (rm, b, fi, fo)
                    })
                    .collect()
            })
            .collect();
        Naive { layers }
    }

    fn predict(&self, x: &[f32; 8]) -> [f32; 6] {
        let mut mean = [0.0f32; 6];
        for particle in &self.layers {
            let mut h = x.to_vec();
            for (l, (w, b, fi, fo)) in particle.iter().enumerate() {
                let mut out = vec![0.0f32; *fo];
                for r in 0..*fo {
                    let mut acc = b[r];
                    for c in 0..*fi {
                        acc += w[r * fi + c] * h[c];
                    }
                    out[r] = if l + 1 < particle.len() {
                        acc.max(0.0)
                    } else {
                        acc
                    };
                }
                h = out;
            }
            for (m, v) in mean.iter_mut().zip(&h) {
                *m += v / self.layers.len() as f32;
            }
        }
        mean
    }
}

fn bench(c: &mut Criterion) {
    let x = [0.1f32, -0.2, 0.3, 0.4, -0.5, 0.6, 0.7, -0.8];
    for width in [32u16, 64] {
        let bytes = image_bytes(width);
        let img = ModelImage::parse(&bytes).unwrap();
        let mut g = c.benchmark_group(format!("car-2x{width}"));
        let mut out = Prediction::default();
        if width == 32 {
            let e = Car2x32::from_image(&img).unwrap();
            let mut s = EnsembleScratch::new();
            g.bench_function("pacoh-core ensemble predict", |b| {
                b.iter(|| e.predict(black_box(&x), &mut s, &mut out))
            });
        } else {
            let e = Car2x64::from_image(&img).unwrap();
            let mut s = EnsembleScratch::new();
            g.bench_function("pacoh-core ensemble predict", |b| {
                b.iter(|| e.predict(black_box(&x), &mut s, &mut out))
            });
        }
        let naive = Naive::new(&img);
        g.bench_function("naive baseline", |b| {
            b.iter(|| naive.predict(black_box(&x)))
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
