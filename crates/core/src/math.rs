//! Small geometric helpers shared by the scene readers and the renderer.

/// Rotation matrix (row-major) of a unit quaternion (w, x, y, z). The caller normalises: the
/// renderer's quaternions are normalised once at load, COLMAP's on read.
#[inline]
pub fn unit_quaternion_matrix([w, x, y, z]: [f64; 4]) -> [[f64; 3]; 3] {
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}
