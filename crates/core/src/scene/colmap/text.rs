//! `cameras.txt` / `images.txt`: whitespace-separated, `#` comments, two lines per image (the
//! second, the 2D points, may be empty and is skipped).

use std::fmt::Write as _;
use std::io::BufRead;
use std::path::Path;

use super::model::{intrinsics_from_model, quaternion_from_rotation, Image, Intrinsics};
use crate::scene::{Camera, SceneError};

/// Lines of a text model, streamed: `images.txt` of a large reconstruction is mostly 2D points
/// we skip, so it is never held in memory whole.
fn lines<'a>(
    path: &'a Path,
    reader: impl BufRead + 'a,
) -> impl Iterator<Item = (usize, Result<String, SceneError>)> + 'a {
    reader.lines().enumerate().map(move |(i, l)| {
        let l = l.map_err(|e| SceneError::malformed(path, format!("line {}: {e}", i + 1)));
        (i + 1, l)
    })
}

fn is_comment(line: &str) -> bool {
    line.trim_start().starts_with('#')
}

fn parse<T: std::str::FromStr>(
    path: &Path,
    line_no: usize,
    what: &str,
    s: &str,
) -> Result<T, SceneError> {
    s.parse()
        .map_err(|_| SceneError::malformed(path, format!("line {line_no}: invalid {what} {s:?}")))
}

pub(super) fn read_cameras(
    path: &Path,
    reader: impl BufRead,
) -> Result<Vec<Intrinsics>, SceneError> {
    let mut out = Vec::new();
    for (line_no, line) in lines(path, reader) {
        let line = line?;
        let line = line.as_str();
        if is_comment(line) || line.trim().is_empty() {
            continue;
        }
        let tok: Vec<&str> = line.split_whitespace().collect();
        let [id, model, width, height, params @ ..] = tok.as_slice() else {
            return Err(SceneError::malformed(
                path,
                format!("line {line_no}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]"),
            ));
        };
        let id: i64 = parse(path, line_no, "camera id", id)?;
        let width: u64 = parse(path, line_no, "width", width)?;
        let height: u64 = parse(path, line_no, "height", height)?;
        let params = params
            .iter()
            .map(|p| parse::<f64>(path, line_no, "camera parameter", p))
            .collect::<Result<Vec<_>, _>>()?;
        let intr = intrinsics_from_model(id, model, width, height, &params)
            .map_err(|m| SceneError::malformed(path, format!("line {line_no}: {m}")))?;
        out.push(intr);
    }
    Ok(out)
}

pub(super) fn read_images(path: &Path, reader: impl BufRead) -> Result<Vec<Image>, SceneError> {
    let mut out = Vec::new();
    // After an image line, the next non-comment line is its 2D points (possibly blank).
    let mut expect_points = false;
    for (line_no, line) in lines(path, reader) {
        let line = line?;
        let line = line.as_str();
        if is_comment(line) {
            continue;
        }
        if expect_points {
            expect_points = false;
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        out.push(parse_image_line(path, line_no, line)?);
        expect_points = true;
    }
    Ok(out)
}

/// `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`; the name is the rest of the line, so names
/// containing spaces survive.
fn parse_image_line(path: &Path, line_no: usize, line: &str) -> Result<Image, SceneError> {
    let mut rest = line.trim();
    let mut tok: Vec<&str> = Vec::with_capacity(9);
    while tok.len() < 9 {
        let Some((t, r)) = rest.split_once(char::is_whitespace) else {
            break;
        };
        tok.push(t);
        rest = r.trim_start();
    }
    let name = rest.trim();
    let [id, qw, qx, qy, qz, tx, ty, tz, cam] = tok.as_slice() else {
        return Err(SceneError::malformed(
            path,
            format!("line {line_no}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"),
        ));
    };
    if name.is_empty() {
        return Err(SceneError::malformed(
            path,
            format!("line {line_no}: missing image name"),
        ));
    }
    let f = |s: &str| parse::<f64>(path, line_no, "pose value", s);
    Ok(Image {
        id: parse(path, line_no, "image id", id)?,
        qvec: [f(qw)?, f(qx)?, f(qy)?, f(qz)?],
        tvec: [f(tx)?, f(ty)?, f(tz)?],
        camera_id: parse(path, line_no, "camera id", cam)?,
        name: name.to_string(),
    })
}

/// Writes `cameras.txt` and `images.txt` into `dir` (created if needed): one PINHOLE camera per
/// image (ids 1..), no 2D points. Numbers use Rust's shortest round-trip formatting, so reading
/// back is exact.
pub fn write_colmap_text(dir: &Path, cams: &[Camera]) -> Result<(), SceneError> {
    std::fs::create_dir_all(dir).map_err(|e| SceneError::io(dir, e))?;
    let mut c = String::from(
        "# Camera list with one line of data per camera:\n\
         #   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n",
    );
    let mut im = String::from(
        "# Image list with two lines of data per image:\n\
         #   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n\
         #   POINTS2D[] as (X, Y, POINT3D_ID)\n",
    );
    for (i, cam) in cams.iter().enumerate() {
        if cam.name.trim() != cam.name || cam.name.is_empty() || cam.name.contains('\n') {
            return Err(SceneError::Inconsistent(format!(
                "{}: image name {:?} cannot be written to images.txt",
                dir.display(),
                cam.name
            )));
        }
        let id = i + 1;
        // Writing to a String cannot fail.
        let _ = writeln!(
            c,
            "{id} PINHOLE {} {} {} {} {} {}",
            cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy
        );
        let [qw, qx, qy, qz] = quaternion_from_rotation(&cam.rotation);
        let [tx, ty, tz] = cam.translation;
        let _ = writeln!(
            im,
            "{id} {qw} {qx} {qy} {qz} {tx} {ty} {tz} {id} {}\n",
            cam.name
        );
    }
    let cp = dir.join("cameras.txt");
    std::fs::write(&cp, c).map_err(|e| SceneError::io(&cp, e))?;
    let ip = dir.join("images.txt");
    std::fs::write(&ip, im).map_err(|e| SceneError::io(&ip, e))
}
