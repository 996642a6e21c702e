//! P1 element geometry: gradients of the three hat functions on a triangle.

use nalgebra::{Matrix2x3, Vector3};

/// Gradients of the barycentric hat functions (columns) of a counter-clockwise triangle.
pub fn hat_gradients(p: [[f64; 2]; 3], area: f64) -> Matrix2x3<f64> {
    let inv = 1.0 / (2.0 * area);
    Matrix2x3::new(
        p[1][1] - p[2][1],
        p[2][1] - p[0][1],
        p[0][1] - p[1][1],
        p[2][0] - p[1][0],
        p[0][0] - p[2][0],
        p[1][0] - p[0][0],
    ) * inv
}

/// The gradient of the P1 interpolant with nodal values `u`.
pub fn gradient(g: &Matrix2x3<f64>, u: [f64; 3]) -> [f64; 2] {
    let v = g * Vector3::from(u);
    [v[0], v[1]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradients_reproduce_linear_functions() {
        let p = [[0.1, 0.2], [1.3, 0.4], [0.5, 1.7]];
        let area = 0.5
            * ((p[1][0] - p[0][0]) * (p[2][1] - p[0][1])
                - (p[2][0] - p[0][0]) * (p[1][1] - p[0][1]));
        let g = hat_gradients(p, area);
        let f = |x: [f64; 2]| 3.0 * x[0] - 2.0 * x[1] + 0.7;
        let d = gradient(&g, [f(p[0]), f(p[1]), f(p[2])]);
        assert!((d[0] - 3.0).abs() < 1e-13 && (d[1] + 2.0).abs() < 1e-13);
    }
}
