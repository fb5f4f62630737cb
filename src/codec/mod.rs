//! Byte formats: the tile payload (`tile`), its raw GPU form (`raw_tile`) and
//! relit-image output (`image_out`); `zstd_pool`, the compression contexts
//! their writers share.

pub mod image_out;
pub mod libjpeg;
pub mod raw_tile;
pub mod tile;
pub mod zstd_pool;
