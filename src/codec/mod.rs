//! Byte formats: the tile payload (`tile`), its raw GPU form (`raw_tile`) and
//! relit-image output (`image_out`).

pub mod image_out;
pub mod raw_tile;
pub mod tile;
