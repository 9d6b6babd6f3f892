//! This package only holds the examples of PACOH-RL, in `examples/`: run one with
//! `cargo run --release -p pacoh-examples --example NAME` (`model_image`, `icem_toy`, `sinusoid`).
