//! The `.lp` light file of RTI tools: a count line N, then N lines `filename x y z`.
//!
//! Pure text → lights, so it can be fuzzed and tested without files. The file name
//! may contain spaces: the last three whitespace-separated fields are the vector.

use std::collections::HashMap;

use super::CaptureError;
use crate::model::LightDir;

/// Parses `.lp` text into (file name as written, normalised light) in file order.
///
/// Blank lines are skipped anywhere; a leading byte-order mark is dropped. Line
/// numbers in errors are 1-based lines of `text`; `file_label` names the file.
pub fn parse_lp(text: &str, file_label: &str) -> Result<Vec<(String, LightDir)>, CaptureError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let file = || file_label.to_string();
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty());
    let Some((count_line, first)) = lines.next() else {
        return Err(CaptureError::NoLights { file: file() });
    };
    let declared: usize = first.parse().map_err(|_| CaptureError::LpSyntax {
        file: file(),
        line: count_line,
        reason: format!("the first line must be the number of lights, found '{first}'"),
    })?;

    let mut lights = Vec::new();
    let mut first_seen: HashMap<&str, usize> = HashMap::new();
    for (line, content) in lines {
        let syntax = |reason: String| CaptureError::LpSyntax {
            file: file(),
            line,
            reason,
        };
        let (name, xyz) = split_lp_line(content)
            .ok_or_else(|| syntax(format!("expected 'filename x y z', found '{content}'")))?;
        let mut v = [0f64; 3];
        for (c, (field, axis)) in v.iter_mut().zip(xyz.iter().zip(["x", "y", "z"])) {
            *c = field
                .parse::<f64>()
                .map_err(|_| syntax(format!("{axis} component '{field}' is not a number")))?;
            if !c.is_finite() {
                return Err(syntax(format!(
                    "{axis} component '{field}' is not a finite number"
                )));
            }
        }
        // The components are finite, so LightDir can only refuse a zero length.
        let dir =
            LightDir::new(v[0], v[1], v[2]).map_err(|_| CaptureError::ZeroLight { file: file(), line })?;
        if let Some(&first_line) = first_seen.get(name) {
            return Err(CaptureError::LpDuplicate {
                file: file(),
                line,
                first_line,
                name: name.to_string(),
            });
        }
        first_seen.insert(name, line);
        lights.push((name.to_string(), dir));
    }
    if lights.len() != declared {
        return Err(CaptureError::LpCount {
            file: file(),
            declared,
            found: lights.len(),
        });
    }
    if lights.is_empty() {
        return Err(CaptureError::NoLights { file: file() });
    }
    Ok(lights)
}

/// Splits `name with spaces  x y z` into the name and the three vector fields.
fn split_lp_line(line: &str) -> Option<(&str, [&str; 3])> {
    let mut rest = line.trim();
    let mut fields = [""; 3];
    for slot in fields.iter_mut().rev() {
        let (head, last) = rest.rsplit_once(char::is_whitespace)?;
        *slot = last;
        rest = head.trim_end();
    }
    (!rest.is_empty()).then_some((rest, fields))
}

/// Decodes a light file's bytes: UTF-8 (BOM dropped), UTF-16 with a BOM, else
/// Latin-1, which Windows RTI tools commonly write and which maps each byte to
/// one character, so accented names still match UTF-8 archive names.
pub(crate) fn decode_text(bytes: &[u8]) -> String {
    let utf16 = |be: bool| {
        let units = bytes[2..].chunks_exact(2).map(|p| {
            let pair = [p[0], p[1]];
            if be {
                u16::from_be_bytes(pair)
            } else {
                u16::from_le_bytes(pair)
            }
        });
        char::decode_utf16(units)
            .map(|c| c.unwrap_or(char::REPLACEMENT_CHARACTER))
            .collect()
    };
    match bytes {
        [0xFF, 0xFE, ..] => utf16(false),
        [0xFE, 0xFF, ..] => utf16(true),
        _ => match std::str::from_utf8(bytes) {
            Ok(s) => s.strip_prefix('\u{feff}').unwrap_or(s).to_string(),
            Err(_) => bytes.iter().map(|&b| b as char).collect(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(d: &LightDir, x: f64, y: f64, z: f64) -> bool {
        let n = (x * x + y * y + z * z).sqrt();
        (d.x - x / n).abs() < 1e-12 && (d.y - y / n).abs() < 1e-12 && (d.z - z / n).abs() < 1e-12
    }

    #[test]
    fn parses_names_with_spaces_and_normalises() {
        let text = "3\r\nimg 01.png 0 0 2\n\n  my  photo 2.jpg\t-0.5 0.25e0 1\nC:\\caps\\x.tif 1 -1 1\n\n";
        let lights = parse_lp(text, "a.lp").unwrap();
        assert_eq!(lights.len(), 3);
        assert_eq!(lights[0].0, "img 01.png");
        assert!(close(&lights[0].1, 0.0, 0.0, 1.0));
        assert_eq!(lights[1].0, "my  photo 2.jpg");
        assert!(close(&lights[1].1, -0.5, 0.25, 1.0));
        assert_eq!(lights[2].0, "C:\\caps\\x.tif");
        assert!(close(&lights[2].1, 1.0, -1.0, 1.0));
    }

    #[test]
    fn refuses_bad_files_with_the_right_error() {
        let err = |t: &str| parse_lp(t, "l.lp").unwrap_err();
        assert!(matches!(err(""), CaptureError::NoLights { .. }));
        assert!(matches!(err("0\n"), CaptureError::NoLights { .. }));
        assert!(matches!(
            err("two\na 0 0 1\n"),
            CaptureError::LpSyntax { line: 1, .. }
        ));
        assert!(matches!(
            err("2\na 0 0 1\n"),
            CaptureError::LpCount {
                declared: 2,
                found: 1,
                ..
            }
        ));
        assert!(matches!(
            err("1\na 0 0 1\nb 0 0 1\n"),
            CaptureError::LpCount {
                declared: 1,
                found: 2,
                ..
            }
        ));
        assert!(matches!(
            err("1\na 0 1\n"),
            CaptureError::LpSyntax { line: 2, .. }
        ));
        assert!(matches!(
            err("1\n0 0 1\n"),
            CaptureError::LpSyntax { line: 2, .. }
        ));
        assert!(matches!(
            err("1\na 0 x 1\n"),
            CaptureError::LpSyntax { line: 2, .. }
        ));
        assert!(matches!(
            err("1\na NaN 0 1\n"),
            CaptureError::LpSyntax { line: 2, .. }
        ));
        assert!(matches!(
            err("1\na 0 inf 1\n"),
            CaptureError::LpSyntax { line: 2, .. }
        ));
        assert!(matches!(
            err("1\n\na 0 0 0\n"),
            CaptureError::ZeroLight { line: 3, .. }
        ));
        assert!(matches!(
            err("2\na 0 0 1\na 1 0 1\n"),
            CaptureError::LpDuplicate {
                line: 3,
                first_line: 2,
                ..
            }
        ));
    }

    proptest::proptest! {
        #[test]
        fn never_panics_on_any_text(text in "\\PC{0,200}") {
            let _ = parse_lp(&text, "fuzz.lp");
        }

        #[test]
        fn round_trips_written_lights(
            lights in proptest::collection::vec(
                ("[A-Za-z0-9_][A-Za-z0-9_ .\\\\/:-]{0,16}", -10.0f64..10.0, -10.0f64..10.0, 0.01f64..10.0),
                1..20,
            )
        ) {
            let mut text = format!("{}\n", lights.len());
            for (i, (name, x, y, z)) in lights.iter().enumerate() {
                text += &format!("{}{i}.png  {x} {y}\t{z}\n", name.trim_end());
            }
            let parsed = parse_lp(&text, "p.lp").unwrap();
            for (i, ((name, x, y, z), (got_name, dir))) in lights.iter().zip(&parsed).enumerate() {
                proptest::prop_assert_eq!(got_name, &format!("{}{i}.png", name.trim_end()));
                proptest::prop_assert_eq!(*dir, LightDir::new(*x, *y, *z).unwrap());
            }
        }
    }

    #[test]
    fn decodes_utf8_utf16_and_latin1() {
        assert_eq!(
            decode_text("\u{feff}1\ncafé.png 0 0 1".as_bytes()),
            "1\ncafé.png 0 0 1"
        );
        assert_eq!(decode_text(b"caf\xe9.png"), "café.png");
        let utf16: Vec<u8> = [0xFF, 0xFE]
            .into_iter()
            .chain("é1".encode_utf16().flat_map(u16::to_le_bytes))
            .collect();
        assert_eq!(decode_text(&utf16), "é1");
    }
}
