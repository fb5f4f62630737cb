//! The errors of reading a capture: one variant per problem a photographer
//! can fix, each naming the file (a path inside the capture).

use crate::model::image::SampleKind;

/// Errors of reading a capture. `name` fields are paths inside the capture.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The capture path does not exist.
    #[error("capture '{path}' not found")]
    NotFound { path: String },
    /// The capture is a file that is not a zip, tar or tar.gz.
    #[error("'{path}' is not a directory, zip, tar or tar.gz (recognised by content)")]
    UnknownFormat { path: String },
    /// No `.lp` light file in the capture.
    #[error("the capture has no .lp light file")]
    NoLpFile,
    /// More than one `.lp` file, so which lights apply is unclear.
    #[error("the capture has several .lp light files: {}", names.join(", "))]
    MultipleLpFiles { names: Vec<String> },
    /// A line of the `.lp` does not parse.
    #[error("{file} line {line}: {reason}")]
    LpSyntax {
        file: String,
        line: usize,
        reason: String,
    },
    /// The `.lp` count line disagrees with its light lines.
    #[error("{file} declares {declared} lights but has {found} light lines")]
    LpCount {
        file: String,
        declared: usize,
        found: usize,
    },
    /// A light vector of zero length.
    #[error("{file} line {line}: the light vector has zero length")]
    ZeroLight { file: String, line: usize },
    /// The same image named twice in the `.lp` (or two names resolving to one file).
    #[error("{file} line {line}: '{name}' is already the image of line {first_line}")]
    LpDuplicate {
        file: String,
        line: usize,
        first_line: usize,
        name: String,
    },
    /// The `.lp` lists no lights.
    #[error("{file} lists no lights")]
    NoLights { file: String },
    /// An image the `.lp` (or capture.json) names is not in the capture.
    #[error("image '{name}' named in {named_in} is not in the capture")]
    MissingImage { name: String, named_in: String },
    /// A name of the `.lp` (or capture.json) matches several files equally well.
    #[error("image '{name}' named in {named_in} matches several files: {}", candidates.join(", "))]
    AmbiguousImage {
        name: String,
        named_in: String,
        candidates: Vec<String>,
    },
    /// A photo that is neither a light image nor the ambient photo.
    #[error("image '{name}' is not named in the light file (and is not the ambient photo)")]
    ExtraImage { name: String },
    /// Several `ambient.*` photos and no capture.json to choose one.
    #[error("several ambient photos: {} (name one in capture.json)", names.join(", "))]
    AmbiguousAmbient { names: Vec<String> },
    /// Two archive members with the same (normalised) name.
    #[error("the archive holds '{name}' twice")]
    DuplicateEntry { name: String },
    /// A member name that is absolute, has a drive letter or `..`, or a NUL.
    #[error("unsafe path '{name}' in the archive (absolute or leaving the capture)")]
    UnsafePath { name: String },
    /// A member or file name that is not valid UTF-8 (shown lossily).
    #[error("name '{name}' is not valid UTF-8")]
    NonUtf8Name { name: String },
    /// A symlink or hard link member, or a directory symlink leading out of the folder.
    #[error("'{name}' is a link (links are refused)")]
    Symlink { name: String },
    /// A member that cannot be read: special file, sparse, encrypted, unknown compression.
    #[error("cannot read '{name}': {reason}")]
    UnsupportedEntry { name: String, reason: String },
    /// More members than `max_entries`.
    #[error("the capture has more than {limit} entries")]
    TooManyEntries { limit: usize },
    /// A member larger than its limit (`max_entry_bytes`, or `max_lp_bytes` for the .lp).
    #[error("'{name}' is {size} bytes, more than the limit of {limit}")]
    EntryTooLarge { name: String, size: u64, limit: u64 },
    /// The archive file is larger than `max_archive_bytes`.
    #[error("the archive is {size} bytes, more than the limit of {limit}")]
    ArchiveTooLarge { size: u64, limit: u64 },
    /// The members together are larger than `max_total_bytes` uncompressed.
    #[error("the capture unpacks to at least {size} bytes, more than the limit of {limit}")]
    TotalTooLarge { size: u64, limit: u64 },
    /// More light images than `max_images`.
    #[error("the light file lists {count} images, more than the limit of {limit}")]
    TooManyImages { count: usize, limit: usize },
    /// An image header claiming more pixels than `max_pixels_per_image`.
    #[error("image '{name}' is {width}×{height}, more than the limit of {limit} pixels")]
    TooManyPixels {
        name: String,
        width: u64,
        height: u64,
        limit: u64,
    },
    /// All images together have more pixels than `max_total_pixels`.
    #[error("the images have {total} pixels together, more than the limit of {limit}")]
    TooManyTotalPixels { total: u64, limit: u64 },
    /// An image of another size than the first light image.
    #[error("image '{name}' is {}×{}, the capture's images are {}×{}", found.0, found.1, expected.0, expected.1)]
    SizeMismatch {
        name: String,
        expected: (u32, u32),
        found: (u32, u32),
    },
    /// A photo whose EXIF orientation differs from the first light image's: a
    /// fixed camera's photos must be turned upright the same way.
    #[error("image '{name}' has EXIF orientation {found}, the capture's first photo has {expected}; the photos of one capture must share one orientation (fix or remove the tags)")]
    MixedOrientation {
        name: String,
        expected: String,
        found: String,
    },
    /// An image of another sample kind than the first light image.
    #[error("image '{name}' has {found:?} samples, the capture's images have {expected:?}")]
    SampleKindMismatch {
        name: String,
        expected: SampleKind,
        found: SampleKind,
    },
    /// An image whose format, bit depth or colour type is not supported.
    #[error("image '{name}' is not supported: {reason}")]
    UnsupportedImage { name: String, reason: String },
    /// An image that fails to decode (truncated, corrupt, empty).
    #[error("image '{name}' is corrupt: {reason}")]
    CorruptImage { name: String, reason: String },
    /// A NaN or infinite sample in a float image.
    #[error("image '{name}' has a non-finite sample at ({x}, {y}) in channel {channel}")]
    NonFiniteSample {
        name: String,
        x: u32,
        y: u32,
        channel: String,
    },
    /// The archive structure is broken (bad headers, truncation, CRC, sizes).
    #[error("corrupt archive: {reason}")]
    CorruptArchive { reason: String },
    /// `capture.json` is not valid JSON of the expected shape.
    #[error("capture.json: {reason}")]
    BadCaptureJson { reason: String },
    /// `decode` asked for an image index outside the light set.
    #[error("image index {index} is outside the capture's {count} images")]
    NoSuchImage { index: usize, count: usize },
    /// A sphere circle that is unusable (outside the image, too small).
    #[error("sphere {circle}: {reason}")]
    BadSphere { circle: String, reason: String },
    /// No light file, and no reflective sphere given or found in the photos.
    #[error("the capture has no .lp or .dome light file and no reflective sphere was found in its {photos} photos (a dark, round region on a lighter background, showing a highlight in most photos); give the sphere as X,Y,R pixels (relume fit --sphere, the upload form's spheres field, or \"spheres\" in capture.json)")]
    NoSphereFound { photos: usize },
    /// The sphere region holds something else (much brighter) in some photos.
    #[error("sphere {circle} is not in every photo: it is missing from {} ({} of {total})", names.join(", "), names.len())]
    SphereNotInAllPhotos {
        circle: String,
        names: Vec<String>,
        total: usize,
    },
    /// Too few photos had a clear highlight to fit.
    #[error("a clear highlight was found in only {found} of {total} photos (at least {needed} needed); missing in: [{}]; ambiguous (two highlights of similar strength) in: [{}]", missing.join(", "), ambiguous.join(", "))]
    TooFewHighlights {
        found: usize,
        total: usize,
        needed: usize,
        missing: Vec<String>,
        ambiguous: Vec<String>,
    },
    /// Too few photos are left once the clipped ones (black or saturated
    /// almost everywhere, docs/CAPTURES.md) are left out.
    #[error("only {remaining} of {total} photos can be fitted (at least {needed} needed): {} are black or saturated in almost every texel", left_out.join(", "))]
    TooFewUsablePhotos {
        remaining: usize,
        total: usize,
        needed: usize,
        left_out: Vec<String>,
    },
    /// A `.dome` light file that does not parse.
    #[error("{file}: {reason}")]
    DomeSyntax { file: String, reason: String },
    /// An I/O error while reading `name`.
    #[error("reading '{name}': {source}")]
    Io {
        name: String,
        #[source]
        source: std::io::Error,
    },
}
