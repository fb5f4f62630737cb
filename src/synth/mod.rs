//! Synthetic captures with analytic ground truth (slippery, bumps, lambert).
//! (Being implemented.)
