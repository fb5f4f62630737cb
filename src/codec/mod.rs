//! Byte formats: the tile payload (`tile`) and relit-image output (`image_out`).

pub mod image_out;
pub mod tile;
