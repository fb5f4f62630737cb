//! Reading capture archives (directory, .zip, .tar, .tar.gz by content): the
//! .lp light file, optional ambient photo and capture.json, image headers
//! checked before any pixel is decoded. (Being implemented.)
