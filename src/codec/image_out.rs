//! Relit images to PNG (8/16-bit), JPEG, WebP and float EXR bytes. (Being implemented.)
