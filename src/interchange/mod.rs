//! Interchange with other tools: HP PTM (.ptm) import/export, multi-channel EXR
//! and PNG map export. (Being implemented.)
