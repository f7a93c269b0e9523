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

/// `x.ceil()`, bit for bit (signed zeros and infinities included; NaN stays NaN), without the library
/// call the baseline x86-64 target makes for it (no SSE4.1 `roundsd`).
#[inline(always)]
pub fn ceil(x: f64) -> f64 {
    // |x| ≥ 2⁵² is already an integer; NaN and ±∞ are returned as they are, as by `ceil`.
    if !(x.abs() < 4_503_599_627_370_496.0) {
        return x;
    }
    let t = x as i64 as f64;
    let c = if t < x { t + 1.0 } else { t };
    // ceil(x) has the sign of x (−0.5 → −0.0).
    c.copysign(x)
}

/// `x.floor()`, bit for bit, as [`ceil`].
#[inline(always)]
pub fn floor(x: f64) -> f64 {
    if !(x.abs() < 4_503_599_627_370_496.0) {
        return x;
    }
    let t = x as i64 as f64;
    let f = if t > x { t - 1.0 } else { t };
    f.copysign(x)
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};

    #[test]
    fn ceil_and_floor_equal_the_library_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            1.5,
            -1.5,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            9.3e18,
            -9.3e18,
            f64::MAX,
            f64::MIN,
        ];
        for _ in 0..200_000 {
            let scale = 10f64.powi(rng.random_range(-8..18));
            values.push(rng.random_range(-1.0..1.0) * scale);
            values.push(f64::from_bits(rng.random()));
        }
        for x in values {
            if x.is_nan() {
                assert!(super::ceil(x).is_nan() && super::floor(x).is_nan());
                continue;
            }
            assert_eq!(super::ceil(x).to_bits(), x.ceil().to_bits(), "ceil({x:e})");
            assert_eq!(
                super::floor(x).to_bits(),
                x.floor().to_bits(),
                "floor({x:e})"
            );
        }
    }
}
