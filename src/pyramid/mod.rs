//! Mip pyramids of the colour and coefficient maps, filtered in coefficient
//! space. (Being implemented.)
