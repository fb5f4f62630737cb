//! Project layouts (issue 22): RTIBuilder projects and folders of them are
//! discovered as one capture each, rooted at the project, and only the files
//! the capture reader reads are sent (no RAW originals); the server reads the
//! sent tar exactly as `relume fit` reads the folder.

use std::path::Path;

use relume::capture::{Capture, CaptureLimits};
use relume::client::{discover, pack, SourceKind};

fn png(path: &Path, value: u8) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let img = image::RgbImage::from_pixel(16, 12, image::Rgb([value, value / 2, 9]));
    img.save(path).unwrap();
}

/// An RTIBuilder project: `.lp` with absolute Windows paths in assembly-files/,
/// photos in jpeg-exports/, originals (RAW and JPEG) in original-captures/.
fn project(root: &Path, photos: usize, raw_bytes: usize) {
    let mut lp = format!("{photos}\n");
    for i in 0..photos {
        png(
            &root.join(format!("jpeg-exports/IMG_{i:04}.png")),
            40 + 20 * i as u8,
        );
        png(&root.join(format!("original-captures/IMG_{i:04}.png")), 1);
        std::fs::write(
            root.join(format!("original-captures/IMG_{i:04}.CR2")),
            vec![0xAB; raw_bytes],
        )
        .unwrap();
        let a = i as f64 * 0.9;
        lp += &format!(
            "C:\\Users\\me\\RTI\\proj\\jpeg-exports\\IMG_{i:04}.png {} {} 0.8\n",
            0.5 * a.cos(),
            0.5 * a.sin()
        );
    }
    std::fs::create_dir_all(root.join("assembly-files")).unwrap();
    std::fs::write(root.join("assembly-files/proj.lp"), lp).unwrap();
    std::fs::create_dir_all(root.join("finished-files")).unwrap();
    std::fs::write(root.join("finished-files/proj.ptm"), vec![1u8; 5000]).unwrap();
}

#[test]
fn a_folder_of_rtibuilder_projects_sends_each_project_once_without_raw_files() {
    let dir = tempfile::tempdir().unwrap();
    let batch = dir.path().join("season");
    let raw = 200_000;
    project(&batch.join("coin"), 8, raw);
    project(&batch.join("tablet"), 7, raw);
    let found = discover(std::slice::from_ref(&batch)).unwrap();
    let roots: Vec<(String, SourceKind)> = found
        .iter()
        .map(|c| (c.path.file_name().unwrap().to_string_lossy().into_owned(), c.kind))
        .collect();
    assert_eq!(
        roots,
        vec![
            ("coin".to_string(), SourceKind::Folder),
            ("tablet".to_string(), SourceKind::Folder)
        ]
    );
    for (source, photos) in found.iter().zip([8usize, 7]) {
        // What relume fit reads from the folder...
        let cap = Capture::open(&source.path, &CaptureLimits::default()).unwrap();
        assert_eq!(cap.image_names().len(), photos);
        assert!(cap.image_names().iter().all(|n| n.starts_with("jpeg-exports/")));
        // ...is exactly what the upload sends: the .lp and its photos.
        let files = pack::capture_files(&source.path).unwrap();
        let names: Vec<&str> = files.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names.len(), photos + 1, "{names:?}");
        assert!(names.contains(&"assembly-files/proj.lp"));
        assert!(names
            .iter()
            .all(|n| !n.contains("original-captures") && !n.contains("finished-files")));
        let digest = pack::hash_folder(&files, |_| {}).unwrap();
        let on_disk: u64 = files.iter().map(|e| e.size).sum();
        // The tar is the files plus headers and padding: far below one RAW file.
        assert!(
            digest.bytes < on_disk + 1024 * (files.len() as u64 + 2),
            "{}",
            digest.bytes
        );
        assert!(digest.bytes < raw as u64, "sent {} bytes", digest.bytes);
        // The server reads the sent tar as relume fit read the folder.
        let tar = dir.path().join("sent.tar");
        std::fs::write(&tar, pack::write_tar(&files, Vec::new()).unwrap()).unwrap();
        let served = Capture::open(&tar, &CaptureLimits::default()).unwrap();
        assert_eq!(served.image_names(), cap.image_names());
        assert_eq!(served.lights(), cap.lights());
    }
}

#[test]
fn a_highlight_rti_folder_and_a_dome_folder_are_captures() {
    let dir = tempfile::tempdir().unwrap();
    let shots = dir.path().join("shots");
    for i in 0..6 {
        png(&shots.join(format!("DSC_{i}.png")), 10 * i as u8);
    }
    std::fs::write(shots.join("DSC_0.NEF"), vec![0u8; 1000]).unwrap();
    let found = discover(std::slice::from_ref(&shots)).unwrap();
    assert_eq!(found.len(), 1);
    let files = pack::capture_files(&shots).unwrap();
    assert_eq!(files.len(), 6, "no RAW file: {files:?}");
    let cap = Capture::open(&shots, &CaptureLimits::default()).unwrap();
    assert!(cap.needs_lights());

    let dome = dir.path().join("dome");
    for i in 0..6 {
        png(&dome.join(format!("p{i}.png")), 10 * i as u8);
    }
    let dirs: Vec<String> = (0..6)
        .map(|i| format!("[{}, 0.3, 0.9]", i as f64 * 0.1))
        .collect();
    std::fs::write(
        dome.join("rig.dome"),
        format!("{{\"directions\": [{}]}}", dirs.join(",")),
    )
    .unwrap();
    let cap = Capture::open(&dome, &CaptureLimits::default()).unwrap();
    assert!(!cap.needs_lights());
    assert_eq!(cap.lights().len(), 6);
    assert!((cap.lights()[5].x - 0.5 / (0.25f64 + 0.09 + 0.81).sqrt()).abs() < 1e-12);
    assert_eq!(cap.light_detection().unwrap().source, "dome");
}
