//! relume: a texture streaming server for relightable surfaces.
//!
//! Layers, bottom up: `model` (the math: basis, fit, evaluate, quantise) and the
//! data formats (`pyramid`, `codec`, `archive`, `interchange`) are pure and
//! synchronous; `capture` reads capture archives; `synth` renders synthetic
//! captures; `pipeline` ties capture → fit → pyramid → archive; `relit` turns
//! stored tiles into relit pixels (the server's and `relume relight`'s one
//! path); the service
//! layers (`store`, `jobs`, `http`) sit on top, `client` talks to a server
//! over HTTP (`relume upload`, `relume status`), and `main.rs` only parses the
//! command line.
#![forbid(unsafe_code)]
// Numeric kernels index several parallel arrays by the same term or channel.
#![allow(clippy::needless_range_loop)]

pub mod archive;
pub mod atomic_file;
pub mod bench;
pub mod capture;
pub mod client;
pub mod codec;
pub mod http;
pub mod interchange;
pub mod jobs;
pub mod model;
pub mod pipeline;
pub mod pyramid;
pub mod relit;
pub mod store;
pub mod synth;
