//! The tile payload: planar, optionally delta-filtered, zstd-compressed. (Being implemented.)
