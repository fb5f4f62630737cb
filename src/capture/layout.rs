//! What a capture folder is, decided in one place for `relume fit` (through
//! [`super::Capture::open`]) and `relume upload` (its folder discovery and the
//! files it sends):
//!
//! - a folder is a capture when it holds a light file (`.lp` or `.dome`)
//!   directly or in RTIBuilder's `assembly-files/`, or, holding no light file
//!   at all, holds photos directly (highlight RTI: the lights are found from
//!   spheres in the photos);
//! - in an RTIBuilder project (rooted at the folder holding `assembly-files/`)
//!   the photos are those the `.lp` names, usually in `jpeg-exports/`;
//!   `original-captures/` (camera originals, often RAW) and `finished-files/`
//!   (RTIBuilder's outputs) are no part of the capture and are never read.

use super::images::has_image_extension;

/// Folders of an RTIBuilder project that are never part of the capture.
const LEFT_OUT_FOLDERS: [&str; 2] = ["original-captures", "finished-files"];

/// True for names inside a folder that is never part of a capture.
pub fn is_left_out(name: &str) -> bool {
    let mut parts: Vec<&str> = name.split('/').collect();
    parts.pop();
    parts
        .iter()
        .any(|p| LEFT_OUT_FOLDERS.iter().any(|f| p.eq_ignore_ascii_case(f)))
}

/// True for a `.lp` or `.dome` file name.
pub fn is_light_file(name: &str) -> bool {
    let ext = name.rsplit_once('.').map(|(_, e)| e);
    ext.is_some_and(|e| e.eq_ignore_ascii_case("lp") || e.eq_ignore_ascii_case("dome"))
}

/// Whether a folder whose (visible, `/`-separated, relative) file names are
/// `names` is a capture (see the module doc). Names deeper than
/// `assembly-files/NAME` need not be listed.
pub fn is_capture_root<S: AsRef<str>>(names: &[S]) -> bool {
    let names: Vec<&str> = names
        .iter()
        .map(AsRef::as_ref)
        .filter(|n| !n.split('/').any(|c| c.starts_with('.')) && !is_left_out(n))
        .collect();
    let light_here = names.iter().any(|n| {
        is_light_file(n)
            && match n.split_once('/') {
                None => true,
                Some((dir, rest)) => dir.eq_ignore_ascii_case("assembly-files") && !rest.contains('/'),
            }
    });
    let any_light = names.iter().any(|n| is_light_file(n));
    let photos_here = names.iter().any(|n| !n.contains('/') && has_image_extension(n));
    light_here || (!any_light && photos_here)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roots_projects_and_batches() {
        assert!(is_capture_root(&["lights.lp", "a.jpg"]));
        assert!(is_capture_root(&[
            "assembly-files/x.lp",
            "jpeg-exports/a.jpg",
            "original-captures/a.CR2"
        ]));
        assert!(is_capture_root(&["IMG_1.JPG", "IMG_2.JPG"]));
        assert!(is_capture_root(&["rig.dome", "IMG_1.JPG"]));
        // A batch of projects: the light files are deeper.
        assert!(!is_capture_root(&[
            "p1/assembly-files/x.lp",
            "p1/jpeg-exports/a.jpg",
            "notes.txt"
        ]));
        assert!(!is_capture_root(&["cover.jpg", "cap/lights.lp"]));
        assert!(!is_capture_root(&["readme.txt"]));
        assert!(is_left_out("original-captures/IMG_1.CR2"));
        assert!(is_left_out("p/Finished-Files/x.ptm"));
        assert!(!is_left_out("original-captures"));
        assert!(!is_left_out("jpeg-exports/a.jpg"));
    }
}
