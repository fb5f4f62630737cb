//! Reading capture archives: a directory, `.zip`, `.tar` or `.tar.gz` (recognised
//! by content, not by name) holding N photos, one `.lp` light file and optionally
//! an ambient photo and `capture.json`.
//!
//! [`Capture::open`] checks everything that can be checked without decoding
//! pixels (archive directory, names, sizes, the `.lp`, pairing of names and files,
//! every image header, the limits); [`Capture::decode`] then decodes one image
//! and is safe to call from many threads at once. The input is untrusted: every
//! size is checked against [`CaptureLimits`] before it is used to allocate.
//!
//! Rules (what RTI users would expect, fixed here):
//! - Exactly one `*.lp` file (case-insensitive extension). Its names are matched
//!   against the capture's files, in order: the path relative to the `.lp`'s
//!   folder (`\` counts as `/`, `..` allowed within the capture); the basename
//!   (after the last `/` or `\`, so `C:\caps\img01.jpg` works) in the `.lp`'s
//!   folder; the basename anywhere, if only one file has it; then the same three
//!   ignoring ASCII case. Two files matching equally is an error, not a guess.
//! - `.lp` text is UTF-8 (BOM allowed), UTF-16 with a BOM, or else Latin-1.
//! - The ambient photo is the image `capture.json` names (`"ambient"`), else the
//!   single `ambient.<image extension>` (any case) that is not a light image, in
//!   the `.lp`'s folder or a folder holding light images (RTIBuilder keeps the
//!   `.lp` apart from the photos). `capture.json` is read from the `.lp`'s folder.
//! - Photos are files with an image extension (png, jpg, jpeg, jpe, jfif, tif,
//!   tiff, exr); their format is read from their content. A photo that is neither
//!   a light image nor the ambient one is an error ([`CaptureError::ExtraImage`]);
//!   other files (README, raw files, nested archives, ...) are ignored, as are
//!   hidden files and folders (`.name`, `__MACOSX`).
//! - All light images share one size and one sample kind (u8, u16 or f32). The
//!   ambient photo has the same size; it may be 8 or 16-bit when the lights are
//!   integer, and must be EXR when the lights are (encoded vs linear values).
//!   Grey and colour may be mixed (grey is one channel).
//! - Archive members: no absolute paths, drive letters or `..`; no symlinks or
//!   hard links; no duplicate names; sizes checked as declared and again while
//!   reading. Directory sources follow a symlink only to a file inside the folder.
//!   Tar and directory names must be UTF-8; zip names without the UTF-8 flag are
//!   read as CP437, as the zip format specifies.

mod dome;
mod images;
pub mod layout;
mod lp;
mod source;
pub mod sphere;

use std::collections::{HashMap, HashSet};
use std::path::Path;

use serde::Deserialize;

use crate::model::image::SampleKind;
use crate::model::{Image, LightDir};
pub(crate) use images::has_image_extension;
use images::Header;
pub use lp::parse_lp;
pub use source::{sniff, ArchiveKind};
use source::{Entry, Source};

/// Bounds on what a capture may make the reader read, allocate and decode.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CaptureLimits {
    /// Size of an archive file (zip, tar or the compressed tar.gz).
    pub max_archive_bytes: u64,
    /// Members of an archive or files of a directory, of any kind.
    pub max_entries: usize,
    /// Uncompressed size of one member.
    pub max_entry_bytes: u64,
    /// Uncompressed size of all members together (for a tar.gz, of the inflated tar).
    pub max_total_bytes: u64,
    /// Light images (lines of the `.lp`).
    pub max_images: usize,
    /// Pixels (width × height) of one image.
    pub max_pixels_per_image: u64,
    /// Pixels of all images together, ambient included.
    pub max_total_pixels: u64,
    /// Size of the `.lp` file (and of `capture.json`).
    pub max_lp_bytes: u64,
}

impl Default for CaptureLimits {
    /// Generous but safe: 8 GiB archive, 10 000 entries, 2 GiB per entry,
    /// 32 GiB uncompressed, 2 000 images of at most 200 MP, 64 G pixels in all,
    /// 16 MiB `.lp`.
    fn default() -> Self {
        const GIB: u64 = 1 << 30;
        CaptureLimits {
            max_archive_bytes: 8 * GIB,
            max_entries: 10_000,
            max_entry_bytes: 2 * GIB,
            max_total_bytes: 32 * GIB,
            max_images: 2_000,
            max_pixels_per_image: 200_000_000,
            max_total_pixels: 64_000_000_000,
            max_lp_bytes: 16 << 20,
        }
    }
}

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

/// `capture.json`: optional, every field optional; unknown fields are ignored.
#[derive(Deserialize, Default)]
struct CaptureJson {
    ambient: Option<String>,
    title: Option<String>,
    /// Highlight RTI: the spheres, each `{"x":…,"y":…,"r":…}`, `[x, y, r]` or `"x,y,r"`.
    #[serde(default)]
    spheres: Vec<CircleJson>,
    /// Highlight RTI: the camera's horizontal field of view (degrees).
    fov_deg: Option<f64>,
    /// Highlight RTI: keep the spheres' pixels in the texture.
    #[serde(default)]
    keep_sphere_pixels: bool,
}

/// A sphere circle as capture.json may write it.
#[derive(Deserialize)]
#[serde(untagged)]
enum CircleJson {
    Object(sphere::Circle),
    Array([f64; 3]),
    Text(String),
}

impl CircleJson {
    fn circle(&self) -> Result<sphere::Circle, CaptureError> {
        let bad = |reason: String| CaptureError::BadCaptureJson { reason };
        match self {
            CircleJson::Object(c) => Ok(*c),
            CircleJson::Array([x, y, r]) => Ok(sphere::Circle { x: *x, y: *y, r: *r }),
            CircleJson::Text(t) => t.parse().map_err(bad),
        }
    }
}

/// Where a capture's lights come from.
enum LightOrigin {
    /// Its `.lp` file.
    Lp,
    /// Its `.dome` file, paired with the photos in name order.
    Dome,
    /// Reflective spheres in the photos; found by [`Capture::locate_lights`].
    Spheres {
        circles: Vec<sphere::Circle>,
        camera: sphere::Camera,
        keep_pixels: bool,
        located: bool,
    },
}

/// One image of the capture: where it is and what its header said.
struct ImageRef {
    entry: usize,
    header: Header,
}

/// An opened, checked capture. `Send + Sync`: decode from many threads at once.
pub struct Capture {
    origin: LightOrigin,
    /// The entries that make up the capture (light file, capture.json, photos).
    members: Vec<usize>,
    detection: Option<crate::model::LightDetection>,
    source: Source,
    entries: Vec<Entry>,
    limits: CaptureLimits,
    lights: Vec<LightDir>,
    names: Vec<String>,
    images: Vec<ImageRef>,
    ambient: Option<ImageRef>,
    title: Option<String>,
}

impl Capture {
    /// Opens a directory, zip, tar or tar.gz and checks it (see the module doc).
    pub fn open(path: &Path, limits: &CaptureLimits) -> Result<Capture, CaptureError> {
        Capture::open_with(path, limits, &sphere::SphereOptions::default())
    }

    /// As [`Capture::open`], with sphere settings that override capture.json's
    /// (used only by captures without a light file).
    pub fn open_with(
        path: &Path,
        limits: &CaptureLimits,
        spheres: &sphere::SphereOptions,
    ) -> Result<Capture, CaptureError> {
        let (source, entries) = source::open(path, limits)?;
        let visible: Vec<usize> = (0..entries.len())
            .filter(|&i| !is_hidden(&entries[i].name) && !layout::is_left_out(&entries[i].name))
            .collect();
        let lp_index = match find_lp(&entries, &visible) {
            Ok(i) => i,
            Err(CaptureError::NoLpFile) => {
                return open_photos(source, entries, &visible, limits, spheres);
            }
            Err(e) => return Err(e),
        };
        let lp = &entries[lp_index];
        let lp_text = lp::decode_text(&source.read_all(lp, limits.max_lp_bytes)?);
        let parsed = parse_lp(&lp_text, &lp.name)?;
        if parsed.len() > limits.max_images {
            return Err(CaptureError::TooManyImages {
                count: parsed.len(),
                limit: limits.max_images,
            });
        }
        let lp_dir = split_name(&lp.name).0;
        let resolver = Resolver::new(&entries, &visible);

        // Light images, in .lp order, each file at most once.
        let mut light_of: HashMap<usize, usize> = HashMap::new(); // entry -> light index
        let mut light_entries = Vec::with_capacity(parsed.len());
        for (i, (name, _)) in parsed.iter().enumerate() {
            let e = resolver.resolve(lp_dir, name, &lp.name)?;
            if let Some(&first) = light_of.get(&e) {
                return Err(CaptureError::LpDuplicate {
                    file: lp.name.clone(),
                    line: lp_line_of(&lp_text, i),
                    first_line: lp_line_of(&lp_text, first),
                    name: name.clone(),
                });
            }
            light_of.insert(e, i);
            light_entries.push(e);
        }

        let json_name = join(lp_dir, "capture.json");
        let json_entry = visible
            .iter()
            .copied()
            .find(|&i| entries[i].name.eq_ignore_ascii_case(&json_name));
        let json = match json_entry {
            Some(i) => {
                let bytes = source.read_all(&entries[i], limits.max_lp_bytes)?;
                serde_json::from_slice::<CaptureJson>(&bytes).map_err(|e| CaptureError::BadCaptureJson {
                    reason: e.to_string(),
                })?
            }
            None => CaptureJson::default(),
        };
        let is_light = |i: usize| light_of.contains_key(&i);
        let ambient_entry = match (&json.ambient, json_entry) {
            (Some(name), Some(j)) => {
                let e = resolver.resolve(lp_dir, name, &entries[j].name)?;
                if is_light(e) {
                    return Err(CaptureError::BadCaptureJson {
                        reason: format!("the ambient photo '{name}' is also a light image of the .lp"),
                    });
                }
                Some(e)
            }
            _ => find_ambient(&entries, &visible, lp_dir, &light_entries, is_light)?,
        };
        let extra = visible.iter().copied().find(|&i| {
            images::has_image_extension(&entries[i].name) && !is_light(i) && ambient_entry != Some(i)
        });
        if let Some(i) = extra {
            return Err(CaptureError::ExtraImage {
                name: entries[i].name.clone(),
            });
        }

        let (images, ambient) = read_headers(&source, &entries, &light_entries, ambient_entry, limits)?;
        let mut members: Vec<usize> = std::iter::once(lp_index).chain(json_entry).collect();
        members.extend(images.iter().map(|r| r.entry));
        members.extend(ambient.as_ref().map(|a| a.entry));
        Ok(Capture {
            origin: LightOrigin::Lp,
            members,
            detection: None,
            names: images.iter().map(|r| entries[r.entry].name.clone()).collect(),
            lights: parsed.into_iter().map(|(_, l)| l).collect(),
            images,
            ambient,
            title: json.title,
            source,
            entries,
            limits: limits.clone(),
        })
    }

    /// The names of the files that make up the capture: the light file (if
    /// any), capture.json (if any), the photos and the ambient photo. What an
    /// upload needs to send; nothing else in the folder is read.
    pub fn member_names(&self) -> Vec<&str> {
        self.members
            .iter()
            .map(|&i| self.entries[i].name.as_str())
            .collect()
    }

    /// True while the lights are still to be found from spheres
    /// ([`Capture::locate_lights`]); [`Capture::lights`] is empty until then.
    pub fn needs_lights(&self) -> bool {
        matches!(self.origin, LightOrigin::Spheres { located: false, .. })
    }

    /// How the lights were obtained, when the capture had no `.lp`.
    pub fn light_detection(&self) -> Option<&crate::model::LightDetection> {
        self.detection.as_ref()
    }

    /// For a capture without a light file: finds every photo's light from the
    /// spheres (decoding each photo once, twice when the spheres are to be
    /// found), keeps the photos with a clear highlight (the others are named
    /// in the detection's warnings) and masks the spheres out of later
    /// decodes unless asked to keep them. Does nothing for other captures.
    pub fn locate_lights(&mut self) -> Result<(), CaptureError> {
        let LightOrigin::Spheres { circles, camera, .. } = &self.origin else {
            return Ok(());
        };
        if !self.needs_lights() {
            return Ok(());
        }
        let (circles, camera) = (circles.clone(), *camera);
        let decode = |i: usize| -> Result<sphere::Luma, CaptureError> {
            let image = self.decode_ref(&self.images[i], None, false)?;
            Ok(sphere::Luma::from_image(&image))
        };
        let found = sphere::locate(
            &self.names,
            self.width(),
            self.height(),
            &circles,
            camera,
            &decode,
        )?;
        let keep: HashSet<usize> = found.kept.iter().copied().collect();
        let dropped: HashSet<usize> = (0..self.images.len())
            .filter(|i| !keep.contains(i))
            .map(|i| self.images[i].entry)
            .collect();
        let mut index = 0;
        self.images.retain(|_| {
            index += 1;
            keep.contains(&(index - 1))
        });
        self.names = self
            .images
            .iter()
            .map(|r| self.entries[r.entry].name.clone())
            .collect();
        self.members.retain(|e| !dropped.contains(e));
        self.lights = found.lights;
        self.detection = Some(found.report);
        if let LightOrigin::Spheres { circles, located, .. } = &mut self.origin {
            *circles = found.circles;
            *located = true;
        }
        Ok(())
    }

    /// Light directions in `.lp` order, normalised.
    pub fn lights(&self) -> &[LightDir] {
        &self.lights
    }

    /// The light images' names inside the capture, in `.lp` order.
    pub fn image_names(&self) -> &[String] {
        &self.names
    }

    pub fn width(&self) -> u32 {
        self.images[0].header.width
    }

    pub fn height(&self) -> u32 {
        self.images[0].header.height
    }

    /// The light images' sample kind (all agree; checked at open).
    pub fn sample_kind(&self) -> SampleKind {
        self.images[0].header.kind
    }

    /// The ambient photo's name inside the capture, if there is one.
    pub fn ambient_name(&self) -> Option<&str> {
        self.ambient.as_ref().map(|a| self.entries[a.entry].name.as_str())
    }

    /// The title from capture.json.
    pub fn title(&self) -> Option<&str> {
        self.title.as_deref()
    }

    /// Decodes light image `i` (in `.lp` order).
    pub fn decode(&self, i: usize) -> Result<Image, CaptureError> {
        self.decode_reusing(i, None)
    }

    /// As [`Capture::decode`], decoding into the storage of `reuse` (an image
    /// of this capture no longer needed) when its sample type matches.
    pub fn decode_reusing(&self, i: usize, reuse: Option<Image>) -> Result<Image, CaptureError> {
        let image = self.images.get(i).ok_or(CaptureError::NoSuchImage {
            index: i,
            count: self.images.len(),
        })?;
        self.decode_ref(image, reuse, true)
    }

    /// Decodes the ambient photo, if the capture has one.
    pub fn decode_ambient(&self) -> Result<Option<Image>, CaptureError> {
        self.ambient
            .as_ref()
            .map(|a| self.decode_ref(a, None, true))
            .transpose()
    }

    /// Decodes one image; with `masked`, located spheres are blacked out
    /// (unless the capture keeps their pixels).
    fn decode_ref(
        &self,
        image: &ImageRef,
        reuse: Option<Image>,
        masked: bool,
    ) -> Result<Image, CaptureError> {
        let entry = &self.entries[image.entry];
        let bytes = self.source.read_all(entry, self.limits.max_entry_bytes)?;
        let mut decoded = images::decode(
            &entry.name,
            &bytes,
            &image.header,
            &self.limits,
            reuse.map(|r| r.data),
        )?;
        if let LightOrigin::Spheres {
            circles,
            keep_pixels: false,
            located: true,
            ..
        } = &self.origin
        {
            if masked {
                circles.iter().for_each(|c| sphere::mask(&mut decoded, c));
            }
        }
        Ok(decoded)
    }
}

impl std::fmt::Debug for Capture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Capture")
            .field("images", &self.names.len())
            .field("size", &(self.width(), self.height()))
            .field("sample_kind", &self.sample_kind())
            .field("ambient", &self.ambient_name())
            .field("title", &self.title)
            .finish_non_exhaustive()
    }
}

/// A capture without `.lp`: its photos are every visible image but the ambient
/// one, in name order; their lights come from a `.dome` file (paired in that
/// order) or from reflective spheres, found later by [`Capture::locate_lights`].
fn open_photos(
    source: Source,
    entries: Vec<Entry>,
    visible: &[usize],
    limits: &CaptureLimits,
    options: &sphere::SphereOptions,
) -> Result<Capture, CaptureError> {
    let photos: Vec<usize> = visible
        .iter()
        .copied()
        .filter(|&i| images::has_image_extension(&entries[i].name))
        .collect();
    if photos.is_empty() {
        return Err(CaptureError::NoLpFile);
    }
    // capture.json: the one nearest the root.
    let json_entry = visible
        .iter()
        .copied()
        .filter(|&i| {
            split_name(&entries[i].name)
                .1
                .eq_ignore_ascii_case("capture.json")
        })
        .min_by_key(|&i| (entries[i].name.matches('/').count(), entries[i].name.clone()));
    let json = match json_entry {
        Some(i) => {
            let bytes = source.read_all(&entries[i], limits.max_lp_bytes)?;
            serde_json::from_slice::<CaptureJson>(&bytes).map_err(|e| CaptureError::BadCaptureJson {
                reason: e.to_string(),
            })?
        }
        None => CaptureJson::default(),
    };
    let resolver = Resolver::new(&entries, visible);
    let json_dir = json_entry.map_or("", |i| split_name(&entries[i].name).0);
    let ambient_entry = match (&json.ambient, json_entry) {
        (Some(name), Some(j)) => Some(resolver.resolve(json_dir, name, &entries[j].name)?),
        _ => {
            let stems: Vec<usize> = photos
                .iter()
                .copied()
                .filter(|&i| {
                    let base = split_name(&entries[i].name).1;
                    base.rsplit_once('.')
                        .is_some_and(|(stem, _)| stem.eq_ignore_ascii_case("ambient"))
                })
                .collect();
            match stems[..] {
                [] => None,
                [one] => Some(one),
                _ => {
                    return Err(CaptureError::AmbiguousAmbient {
                        names: stems.iter().map(|&i| entries[i].name.clone()).collect(),
                    })
                }
            }
        }
    };
    let mut lights_entries: Vec<usize> = photos.into_iter().filter(|&i| Some(i) != ambient_entry).collect();
    lights_entries.sort_by(|&a, &b| entries[a].name.cmp(&entries[b].name));
    if lights_entries.is_empty() {
        return Err(CaptureError::NoLpFile);
    }
    if lights_entries.len() > limits.max_images {
        return Err(CaptureError::TooManyImages {
            count: lights_entries.len(),
            limit: limits.max_images,
        });
    }
    let dome_files: Vec<usize> = visible
        .iter()
        .copied()
        .filter(|&i| extension(&entries[i].name).eq_ignore_ascii_case("dome"))
        .collect();
    if dome_files.len() > 1 {
        return Err(CaptureError::MultipleLpFiles {
            names: dome_files.iter().map(|&i| entries[i].name.clone()).collect(),
        });
    }
    let (images, ambient) = read_headers(&source, &entries, &lights_entries, ambient_entry, limits)?;
    let (width, height) = (images[0].header.width, images[0].header.height);
    let names: Vec<String> = images.iter().map(|r| entries[r.entry].name.clone()).collect();
    let mut members: Vec<usize> = dome_files.iter().copied().chain(json_entry).collect();
    members.extend(images.iter().map(|r| r.entry));
    members.extend(ambient.as_ref().map(|a| a.entry));
    let (origin, lights, detection) = match dome_files.first() {
        Some(&d) => {
            let text = lp::decode_text(&source.read_all(&entries[d], limits.max_lp_bytes)?);
            let lights = dome::parse_dome(&text, &entries[d].name)?;
            if lights.len() != names.len() {
                return Err(CaptureError::DomeSyntax {
                    file: entries[d].name.clone(),
                    reason: format!(
                        "it lists {} lights but the capture has {} photos (paired in name order)",
                        lights.len(),
                        names.len()
                    ),
                });
            }
            let report = dome::report(&names, &lights);
            (LightOrigin::Dome, lights, Some(report))
        }
        None => {
            let given: Vec<sphere::Circle> = if options.circles.is_empty() {
                json.spheres
                    .iter()
                    .map(CircleJson::circle)
                    .collect::<Result<_, _>>()?
            } else {
                options.circles.clone()
            };
            for c in &given {
                c.check_inside(width, height)?;
            }
            let camera = sphere::Camera::from_fov(options.fov_deg.or(json.fov_deg))?;
            let origin = LightOrigin::Spheres {
                circles: given,
                camera,
                keep_pixels: options.keep_pixels || json.keep_sphere_pixels,
                located: false,
            };
            (origin, Vec::new(), None)
        }
    };
    Ok(Capture {
        origin,
        members,
        detection,
        names,
        lights,
        images,
        ambient,
        title: json.title,
        source,
        entries,
        limits: limits.clone(),
    })
}

/// The single visible `*.lp` entry.
fn find_lp(entries: &[Entry], visible: &[usize]) -> Result<usize, CaptureError> {
    let lp_files: Vec<usize> = visible
        .iter()
        .copied()
        .filter(|&i| extension(&entries[i].name).eq_ignore_ascii_case("lp"))
        .collect();
    match lp_files[..] {
        [] => Err(CaptureError::NoLpFile),
        [one] => Ok(one),
        _ => Err(CaptureError::MultipleLpFiles {
            names: lp_files.iter().map(|&i| entries[i].name.clone()).collect(),
        }),
    }
}

/// The single `ambient.<image ext>` that is not a light image, in the `.lp`'s
/// folder or a folder of light images.
fn find_ambient(
    entries: &[Entry],
    visible: &[usize],
    lp_dir: &str,
    light_entries: &[usize],
    is_light: impl Fn(usize) -> bool,
) -> Result<Option<usize>, CaptureError> {
    let mut folders: HashSet<&str> = light_entries
        .iter()
        .map(|&e| split_name(&entries[e].name).0)
        .collect();
    folders.insert(lp_dir);
    let candidates: Vec<usize> = visible
        .iter()
        .copied()
        .filter(|&i| {
            let (dir, base) = split_name(&entries[i].name);
            let stem = base.rsplit_once('.').map_or("", |(stem, _)| stem);
            !is_light(i)
                && folders.contains(dir)
                && images::has_image_extension(base)
                && stem.eq_ignore_ascii_case("ambient")
        })
        .collect();
    match candidates[..] {
        [] => Ok(None),
        [one] => Ok(Some(one)),
        _ => Err(CaptureError::AmbiguousAmbient {
            names: candidates.iter().map(|&i| entries[i].name.clone()).collect(),
        }),
    }
}

/// Reads every image header (no pixels): one size and sample kind for the
/// lights, the ambient's size and value space matching, pixel totals in limits.
fn read_headers(
    source: &Source,
    entries: &[Entry],
    light_entries: &[usize],
    ambient_entry: Option<usize>,
    limits: &CaptureLimits,
) -> Result<(Vec<ImageRef>, Option<ImageRef>), CaptureError> {
    let mut total_pixels = 0u64;
    let mut read = |e: usize| -> Result<ImageRef, CaptureError> {
        let stream = std::io::BufReader::new(source.stream(&entries[e])?);
        let header = images::read_header(&entries[e].name, stream, limits)?;
        total_pixels = total_pixels.saturating_add(header.pixels());
        if total_pixels > limits.max_total_pixels {
            return Err(CaptureError::TooManyTotalPixels {
                total: total_pixels,
                limit: limits.max_total_pixels,
            });
        }
        Ok(ImageRef { entry: e, header })
    };
    let kind_mismatch = |r: &ImageRef, first: &Header| CaptureError::SampleKindMismatch {
        name: entries[r.entry].name.clone(),
        expected: first.kind,
        found: r.header.kind,
    };
    let mut lights: Vec<ImageRef> = Vec::with_capacity(light_entries.len());
    for &e in light_entries {
        let image = read(e)?;
        if let Some(first) = lights.first().map(|f| f.header) {
            check_same_size(&entries[e].name, &first, &image.header)?;
            if image.header.kind != first.kind {
                return Err(kind_mismatch(&image, &first));
            }
        }
        lights.push(image);
    }
    let first = lights[0].header;
    let ambient = ambient_entry.map(&mut read).transpose()?;
    if let Some(a) = &ambient {
        check_same_size(&entries[a.entry].name, &first, &a.header)?;
        // 8 and 16-bit mix (both encoded values); float (linear) only with float.
        if (a.header.kind == SampleKind::F32) != (first.kind == SampleKind::F32) {
            return Err(kind_mismatch(a, &first));
        }
    }
    Ok((lights, ambient))
}

fn check_same_size(name: &str, expected: &Header, found: &Header) -> Result<(), CaptureError> {
    if (found.width, found.height) != (expected.width, expected.height) {
        return Err(CaptureError::SizeMismatch {
            name: name.to_string(),
            expected: (expected.width, expected.height),
            found: (found.width, found.height),
        });
    }
    Ok(())
}

/// The 1-based text line of light `index` (blank lines are skipped by the parser).
fn lp_line_of(text: &str, index: usize) -> usize {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .nth(index + 1)
        .map_or(0, |(n, _)| n + 1)
}

/// Hidden: any component starting with `.` (also macOS `._x` forks) or `__MACOSX`.
fn is_hidden(name: &str) -> bool {
    name.split('/').any(|c| c.starts_with('.') || c == "__MACOSX")
}

fn extension(name: &str) -> &str {
    split_name(name).1.rsplit_once('.').map_or("", |(_, ext)| ext)
}

/// (folder, basename) of a `/`-separated name; folder "" at the root.
fn split_name(name: &str) -> (&str, &str) {
    name.rsplit_once('/').unwrap_or(("", name))
}

fn join(dir: &str, name: &str) -> String {
    if dir.is_empty() {
        name.to_string()
    } else {
        format!("{dir}/{name}")
    }
}

/// `dir/rel` with `\` as `/`, `.` dropped and `..` applied; None if it leaves the root.
fn normalise_in(dir: &str, rel: &str) -> Option<String> {
    let rel = rel.replace('\\', "/");
    let mut parts: Vec<&str> = dir.split('/').filter(|p| !p.is_empty()).collect();
    for part in rel.split('/') {
        match part {
            "" | "." => {}
            ".." => {
                parts.pop()?;
            }
            p => parts.push(p),
        }
    }
    Some(parts.join("/"))
}

/// Matches `.lp` names to entries (the rule is in the module doc).
struct Resolver<'e> {
    entries: &'e [Entry],
    exact: HashMap<&'e str, usize>,
    lower: HashMap<String, Vec<usize>>,
    by_base: HashMap<&'e str, Vec<usize>>,
    by_lower_base: HashMap<String, Vec<usize>>,
}

impl<'e> Resolver<'e> {
    fn new(entries: &'e [Entry], visible: &[usize]) -> Self {
        let mut r = Resolver {
            entries,
            exact: HashMap::new(),
            lower: HashMap::new(),
            by_base: HashMap::new(),
            by_lower_base: HashMap::new(),
        };
        for &i in visible {
            let name = entries[i].name.as_str();
            let base = split_name(name).1;
            r.exact.insert(name, i);
            r.lower.entry(name.to_ascii_lowercase()).or_default().push(i);
            r.by_base.entry(base).or_default().push(i);
            r.by_lower_base
                .entry(base.to_ascii_lowercase())
                .or_default()
                .push(i);
        }
        r
    }

    /// The entry `name` (as written in the file `named_in`) refers to.
    fn resolve(&self, lp_dir: &str, name: &str, named_in: &str) -> Result<usize, CaptureError> {
        let absolute = name.starts_with(['/', '\\']) || name.as_bytes().get(1) == Some(&b':');
        let relative = if absolute {
            None
        } else {
            normalise_in(lp_dir, name)
        };
        let base = name.rsplit(['/', '\\']).next().unwrap_or(name);
        let in_dir = join(lp_dir, base);
        let pick = |found: Option<&Vec<usize>>| -> Result<Option<usize>, CaptureError> {
            match found.map(Vec::as_slice) {
                None | Some([]) => Ok(None),
                Some([one]) => Ok(Some(*one)),
                Some(many) => Err(CaptureError::AmbiguousImage {
                    name: name.to_string(),
                    named_in: named_in.to_string(),
                    candidates: many.iter().map(|&i| self.entries[i].name.clone()).collect(),
                }),
            }
        };
        let exact = |n: &str| self.exact.get(n).copied();
        let lower = |n: &str| pick(self.lower.get(&n.to_ascii_lowercase()));
        let candidates = [
            relative.as_deref().and_then(exact),
            exact(&in_dir),
            pick(self.by_base.get(base))?,
        ];
        if let Some(found) = candidates.into_iter().flatten().next() {
            return Ok(found);
        }
        let folded = [
            relative.as_deref().map(lower).transpose()?.flatten(),
            lower(&in_dir)?,
            pick(self.by_lower_base.get(&base.to_ascii_lowercase()))?,
        ];
        folded
            .into_iter()
            .flatten()
            .next()
            .ok_or_else(|| CaptureError::MissingImage {
                name: name.to_string(),
                named_in: named_in.to_string(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capture_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<Capture>();
    }

    #[test]
    fn normalise_in_applies_dots_within_root() {
        assert_eq!(normalise_in("a/b", "..\\c/./d.png").as_deref(), Some("a/c/d.png"));
        assert_eq!(normalise_in("", "x.png").as_deref(), Some("x.png"));
        assert_eq!(normalise_in("a", "../../x.png"), None);
    }

    #[test]
    fn hidden_names() {
        assert!(is_hidden("__MACOSX/cap/._img.jpg"));
        assert!(is_hidden("cap/.DS_Store"));
        assert!(!is_hidden("cap/img.jpg"));
    }

    #[test]
    fn lp_line_of_skips_blank_lines() {
        let text = "2\n\na 0 0 1\n\nb 0 0 1\n";
        assert_eq!(lp_line_of(text, 0), 3);
        assert_eq!(lp_line_of(text, 1), 5);
    }
}
