//! The object store's names: what this server writes for a scene's input, a job attempt's
//! field and a kept edit, and whose an object is.

pub(super) fn input_object(id: &str) -> String {
    format!("input/{id}.tar")
}

/// The scene (and kept edit) an object of this server belongs to, from its name.
pub(super) fn object_owner(name: &str) -> Option<(String, Option<String>)> {
    let stem = name.strip_suffix(".tar")?;
    let (kind, rest) = stem.split_once('/')?;
    let (scene, below) = match rest.split_once('/') {
        Some((scene, below)) => (scene, Some(below)),
        None => (rest, None),
    };
    if !crate::store::valid_id(scene) {
        return None;
    }
    match (kind, below) {
        ("input", None) | ("field", None) => Some((scene.to_string(), None)),
        ("field", Some(attempt)) if attempt.parse::<u32>().is_ok() => {
            Some((scene.to_string(), None))
        }
        ("edit", Some(eid)) if crate::store::valid_id(eid) => {
            Some((scene.to_string(), Some(eid.to_string())))
        }
        _ => None,
    }
}

/// Job attempt `attempt`'s field of scene `id`.
pub(super) fn field_object(id: &str, attempt: u32) -> String {
    format!("field/{id}/{attempt}.tar")
}

/// Where a field was kept before fields were kept per attempt (read, and deleted with its scene).
pub(super) fn legacy_field_object(id: &str) -> String {
    format!("field/{id}.tar")
}

pub(super) fn edit_object(scene: &str, eid: &str) -> String {
    format!("edit/{scene}/{eid}.tar")
}
