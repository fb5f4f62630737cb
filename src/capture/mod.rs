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

mod bands;
mod dome;
mod error;
mod images;
pub mod layout;
mod lp;
mod open;
mod orientation;
mod source;
pub mod sphere;

use std::collections::{HashMap, HashSet};
use std::path::Path;

use serde::Deserialize;

use crate::model::image::SampleKind;
use crate::model::{Image, LightDir};
pub use bands::PhotoRows;
pub use error::CaptureError;
pub(crate) use images::has_image_extension;
use images::Header;
pub use lp::parse_lp;
use open::*;
pub use source::{inflate_tar_gz, inflations, sniff, ArchiveKind};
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
    /// How the 8/16-bit photos encode light: `srgb` (a camera's, the
    /// default) or `linear` (codes proportional to radiance, as `relume synth`
    /// writes). Only the photometric-stereo normals use it (docs/CONVENTIONS.md,
    /// "Normals from the capture").
    photo_encoding: Option<String>,
}

impl CaptureJson {
    /// `photo_encoding`: absent or `srgb` → false, `linear` → true.
    fn linear_photos(&self) -> Result<bool, CaptureError> {
        match self.photo_encoding.as_deref().map(str::trim) {
            None => Ok(false),
            Some(e) if e.eq_ignore_ascii_case("srgb") => Ok(false),
            Some(e) if e.eq_ignore_ascii_case("linear") => Ok(true),
            Some(e) => Err(CaptureError::BadCaptureJson {
                reason: format!(
                    "photo_encoding '{}' (use srgb or linear)",
                    e.chars().take(40).collect::<String>()
                ),
            }),
        }
    }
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
    /// capture.json says the photos' codes are linear (not sRGB-encoded).
    linear_photos: bool,
    /// Photos the fit found clipped and left out ([`Capture::leave_out`]).
    left_out: Vec<crate::model::fit::LeftOutPhoto>,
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
        let json = read_capture_json(&source, json_entry.map(|i| &entries[i]), limits)?;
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
            // .lp directions are in the stored pixels' frame; the photos are turned upright
            lights: parsed
                .into_iter()
                .map(|(_, l)| orientation::turn_light(l, images[0].header.orientation))
                .collect(),
            images,
            ambient,
            linear_photos: json.linear_photos()?,
            title: json.title,
            source,
            entries,
            limits: limits.clone(),
            left_out: Vec::new(),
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

    /// Leaves the light photos `photos` (indices in `.lp` order) out of the
    /// capture: the fit found them clipped (docs/CAPTURES.md, "What a fit
    /// leaves out"). Refused, naming them, when fewer than `needed` photos
    /// would remain; then the capture is unchanged.
    pub fn leave_out(
        &mut self,
        photos: &[(usize, crate::model::fit::LeftOutPhoto)],
        needed: usize,
    ) -> Result<(), CaptureError> {
        let out: HashSet<usize> = photos
            .iter()
            .map(|(i, _)| *i)
            .filter(|&i| i < self.images.len())
            .collect();
        let remaining = self.images.len() - out.len();
        if remaining < needed {
            let mut left_out: Vec<usize> = out.into_iter().collect();
            left_out.sort_unstable();
            return Err(CaptureError::TooFewUsablePhotos {
                remaining,
                total: self.images.len(),
                needed,
                left_out: left_out.iter().map(|&i| self.names[i].clone()).collect(),
            });
        }
        let dropped: HashSet<usize> = out.iter().map(|&i| self.images[i].entry).collect();
        let keep = |i: &usize| !out.contains(i);
        let mut index = 0..;
        self.images.retain(|_| keep(&index.next().expect("unbounded")));
        let mut index = 0..;
        self.lights.retain(|_| keep(&index.next().expect("unbounded")));
        let mut index = 0..;
        self.names.retain(|_| keep(&index.next().expect("unbounded")));
        self.members.retain(|e| !dropped.contains(e));
        self.left_out.extend(photos.iter().map(|(_, p)| p.clone()));
        Ok(())
    }

    /// The photos [`Capture::leave_out`] left out, in the order it was told.
    pub fn left_out(&self) -> &[crate::model::fit::LeftOutPhoto] {
        &self.left_out
    }

    /// Light directions in `.lp` order, normalised.
    pub fn lights(&self) -> &[LightDir] {
        &self.lights
    }

    /// The light images' names inside the capture, in `.lp` order.
    pub fn image_names(&self) -> &[String] {
        &self.names
    }

    /// Width of the photos as displayed (after their EXIF orientation).
    pub fn width(&self) -> u32 {
        self.images[0].header.displayed_size().0
    }

    /// Height of the photos as displayed (after their EXIF orientation).
    pub fn height(&self) -> u32 {
        self.images[0].header.displayed_size().1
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

    /// Whether capture.json says the photos' codes are linear in radiance
    /// (`"photo_encoding": "linear"`) rather than sRGB-encoded (the default).
    pub fn linear_photos(&self) -> bool {
        self.linear_photos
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
        // Upright before the sphere search and masking, whose circles are in
        // displayed pixels (a no-op for the usual orientation 1).
        decoded = orientation::apply(decoded, image.header.orientation);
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
