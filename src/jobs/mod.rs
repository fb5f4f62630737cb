//! Background fitting jobs. (Being implemented.)
