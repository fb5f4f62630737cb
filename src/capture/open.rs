//! Opening a capture: finding the `.lp` and the ambient photo, pairing the
//! `.lp`'s names with the capture's files ([`Resolver`]), reading every
//! image header; and the capture without `.lp` ([`open_photos`]).

use super::*;

/// A capture without `.lp`: its photos are every visible image but the ambient
/// one, in name order; their lights come from a `.dome` file (paired in that
/// order) or from reflective spheres, found later by [`Capture::locate_lights`].
pub(super) fn open_photos(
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
    let json = read_capture_json(&source, json_entry.map(|i| &entries[i]), limits)?;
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
    let (width, height) = images[0].header.displayed_size();
    let names: Vec<String> = images.iter().map(|r| entries[r.entry].name.clone()).collect();
    let mut members: Vec<usize> = dome_files.iter().copied().chain(json_entry).collect();
    members.extend(images.iter().map(|r| r.entry));
    members.extend(ambient.as_ref().map(|a| a.entry));
    let (origin, lights, detection) = match dome_files.first() {
        Some(&d) => {
            let text = lp::decode_text(&source.read_all(&entries[d], limits.max_lp_bytes)?);
            // .dome directions are in the stored pixels' frame; the photos are turned upright
            let lights: Vec<LightDir> = dome::parse_dome(&text, &entries[d].name)?
                .into_iter()
                .map(|l| orientation::turn_light(l, images[0].header.orientation))
                .collect();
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
        linear_photos: json.linear_photos()?,
        title: json.title,
        source,
        entries,
        limits: limits.clone(),
        left_out: Vec::new(),
    })
}

/// The single visible `*.lp` entry.
/// Parses `capture.json` (`entry`, read within the `.lp` size limit); no
/// such file: every field unset.
pub(super) fn read_capture_json(
    source: &Source,
    entry: Option<&Entry>,
    limits: &CaptureLimits,
) -> Result<CaptureJson, CaptureError> {
    let Some(entry) = entry else {
        return Ok(CaptureJson::default());
    };
    let bytes = source.read_all(entry, limits.max_lp_bytes)?;
    serde_json::from_slice::<CaptureJson>(&bytes).map_err(|e| CaptureError::BadCaptureJson {
        reason: e.to_string(),
    })
}

pub(super) fn find_lp(entries: &[Entry], visible: &[usize]) -> Result<usize, CaptureError> {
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
pub(super) fn find_ambient(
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
pub(super) fn read_headers(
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

/// Same stored size and the same orientation (so the same displayed size).
pub(super) fn check_same_size(name: &str, expected: &Header, found: &Header) -> Result<(), CaptureError> {
    if found.orientation != expected.orientation {
        return Err(CaptureError::MixedOrientation {
            name: name.to_string(),
            expected: orientation::describe(expected.orientation),
            found: orientation::describe(found.orientation),
        });
    }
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
pub(super) fn lp_line_of(text: &str, index: usize) -> usize {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .nth(index + 1)
        .map_or(0, |(n, _)| n + 1)
}

/// Hidden: any component starting with `.` (also macOS `._x` forks) or `__MACOSX`.
pub(super) fn is_hidden(name: &str) -> bool {
    name.split('/').any(|c| c.starts_with('.') || c == "__MACOSX")
}

pub(super) fn extension(name: &str) -> &str {
    split_name(name).1.rsplit_once('.').map_or("", |(_, ext)| ext)
}

/// (folder, basename) of a `/`-separated name; folder "" at the root.
pub(super) fn split_name(name: &str) -> (&str, &str) {
    name.rsplit_once('/').unwrap_or(("", name))
}

pub(super) fn join(dir: &str, name: &str) -> String {
    if dir.is_empty() {
        name.to_string()
    } else {
        format!("{dir}/{name}")
    }
}

/// `dir/rel` with `\` as `/`, `.` dropped and `..` applied; None if it leaves the root.
pub(super) fn normalise_in(dir: &str, rel: &str) -> Option<String> {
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
pub(super) struct Resolver<'e> {
    entries: &'e [Entry],
    exact: HashMap<&'e str, usize>,
    lower: HashMap<String, Vec<usize>>,
    by_base: HashMap<&'e str, Vec<usize>>,
    by_lower_base: HashMap<String, Vec<usize>>,
}

impl<'e> Resolver<'e> {
    pub(super) fn new(entries: &'e [Entry], visible: &[usize]) -> Self {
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
    pub(super) fn resolve(&self, lp_dir: &str, name: &str, named_in: &str) -> Result<usize, CaptureError> {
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
