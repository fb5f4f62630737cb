//! The HTTP service (axum). (Being implemented.)
