//! Metadata and blob stores behind small traits. (Being implemented.)
