//! Unicycle kinematics and one RK4 step with its exact sensitivities.
//!
//! The SQP linearises `x_{k+1} = F(x_k, u_k)` around the current iterate; the Jacobians are
//! propagated through the four RK4 stages by the chain rule (not finite differences), so the
//! linearised dynamics in the QP are exact to rounding.

/// Robot pose (x m, y m, heading rad).
pub type State = [f64; 3];
/// Control (forward speed m/s, turn rate rad/s).
pub type Control = [f64; 2];
/// dF/dx, row-major.
pub type Mat3 = [[f64; 3]; 3];
/// dF/du, row-major (3 rows, 2 columns).
pub type Mat32 = [[f64; 2]; 3];

/// Continuous-time unicycle `x' = v cos th, y' = v sin th, th' = w`.
pub fn unicycle(x: &State, u: &Control) -> State {
    let (s, c) = x[2].sin_cos();
    [u[0] * c, u[0] * s, u[1]]
}

/// Jacobians of [`unicycle`] with respect to the state and the control.
fn unicycle_jac(x: &State, u: &Control) -> (Mat3, Mat32) {
    let (s, c) = x[2].sin_cos();
    let fx = [[0.0, 0.0, -u[0] * s], [0.0, 0.0, u[0] * c], [0.0, 0.0, 0.0]];
    let fu = [[c, 0.0], [s, 0.0], [0.0, 1.0]];
    (fx, fu)
}

fn axpy(x: &State, h: f64, k: &State) -> State {
    [x[0] + h * k[0], x[1] + h * k[1], x[2] + h * k[2]]
}

fn mul33(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    r
}

fn mul32(a: &Mat3, b: &Mat32) -> Mat32 {
    let mut r = [[0.0; 2]; 3];
    for i in 0..3 {
        for j in 0..2 {
            r[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    r
}

/// One RK4 step of length `h`.
pub fn rk4(x: &State, u: &Control, h: f64) -> State {
    let k1 = unicycle(x, u);
    let k2 = unicycle(&axpy(x, 0.5 * h, &k1), u);
    let k3 = unicycle(&axpy(x, 0.5 * h, &k2), u);
    let k4 = unicycle(&axpy(x, h, &k3), u);
    let mut out = *x;
    for i in 0..3 {
        out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    out
}

/// One RK4 step and its exact Jacobians `(F, dF/dx, dF/du)`.
pub fn rk4_with_sensitivities(x: &State, u: &Control, h: f64) -> (State, Mat3, Mat32) {
    const I3: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    // Stage i evaluates f at x_i = x + c_i h k_{i-1}; dx_i/dx = I + c_i h dk_{i-1}/dx and
    // dx_i/du = c_i h dk_{i-1}/du, then dk_i = f_x(x_i) dx_i + f_u(x_i) du.
    let mut xs = *x;
    let mut dxs_dx = I3;
    let mut dxs_du = [[0.0; 2]; 3];
    let weights = [1.0, 2.0, 2.0, 1.0];
    let next_c = [0.5, 0.5, 1.0];
    let mut sum_k = [0.0; 3];
    let mut sum_kx = [[0.0; 3]; 3];
    let mut sum_ku = [[0.0; 2]; 3];
    for stage in 0..4 {
        let k = unicycle(&xs, u);
        let (fx, fu) = unicycle_jac(&xs, u);
        let kx = mul33(&fx, &dxs_dx);
        let mut ku = mul32(&fx, &dxs_du);
        for i in 0..3 {
            for j in 0..2 {
                ku[i][j] += fu[i][j];
            }
        }
        let wgt = weights[stage];
        for i in 0..3 {
            sum_k[i] += wgt * k[i];
            for j in 0..3 {
                sum_kx[i][j] += wgt * kx[i][j];
            }
            for j in 0..2 {
                sum_ku[i][j] += wgt * ku[i][j];
            }
        }
        if stage < 3 {
            let c = next_c[stage] * h;
            xs = axpy(x, c, &k);
            for i in 0..3 {
                for j in 0..3 {
                    dxs_dx[i][j] = I3[i][j] + c * kx[i][j];
                }
                for j in 0..2 {
                    dxs_du[i][j] = c * ku[i][j];
                }
            }
        }
    }
    let mut xn = *x;
    let mut a = I3;
    let mut b = [[0.0; 2]; 3];
    for i in 0..3 {
        xn[i] += h / 6.0 * sum_k[i];
        for j in 0..3 {
            a[i][j] += h / 6.0 * sum_kx[i][j];
        }
        for j in 0..2 {
            b[i][j] = h / 6.0 * sum_ku[i][j];
        }
    }
    (xn, a, b)
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let r = (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
    if r <= -std::f64::consts::PI {
        r + two_pi
    } else {
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensitivities_match_central_differences() {
        let h = 0.2;
        let cases = [
            ([0.3, -1.2, 0.7], [0.4, -0.6]),
            ([-2.0, 1.0, -2.9], [-0.5, 0.785]),
            ([0.0, 0.0, 0.0], [0.0, 0.0]),
        ];
        for (x, u) in cases {
            let (xn, a, b) = rk4_with_sensitivities(&x, &u, h);
            assert_eq!(xn, rk4(&x, &u, h));
            let eps = 1e-6;
            for j in 0..3 {
                let (mut xp, mut xm) = (x, x);
                xp[j] += eps;
                xm[j] -= eps;
                let (fp, fm) = (rk4(&xp, &u, h), rk4(&xm, &u, h));
                for i in 0..3 {
                    let fd = (fp[i] - fm[i]) / (2.0 * eps);
                    assert!(
                        (fd - a[i][j]).abs() < 1e-8,
                        "A[{i}][{j}] {fd} vs {}",
                        a[i][j]
                    );
                }
            }
            for j in 0..2 {
                let (mut up, mut um) = (u, u);
                up[j] += eps;
                um[j] -= eps;
                let (fp, fm) = (rk4(&x, &up, h), rk4(&x, &um, h));
                for i in 0..3 {
                    let fd = (fp[i] - fm[i]) / (2.0 * eps);
                    assert!(
                        (fd - b[i][j]).abs() < 1e-8,
                        "B[{i}][{j}] {fd} vs {}",
                        b[i][j]
                    );
                }
            }
        }
    }

    #[test]
    fn rk4_matches_the_exact_arc() {
        // Constant (v, w) traces a circular arc with a closed form; RK4 is 4th order so one
        // 0.2 s step is accurate to ~1e-6 here.
        let (x, u, h): (State, Control, f64) = ([0.5, -0.3, 0.4], [0.5, 0.785], 0.2);
        let th1 = x[2] + u[1] * h;
        let exact = [
            x[0] + u[0] / u[1] * (th1.sin() - x[2].sin()),
            x[1] - u[0] / u[1] * (th1.cos() - x[2].cos()),
            th1,
        ];
        let got = rk4(&x, &u, h);
        for i in 0..3 {
            assert!((got[i] - exact[i]).abs() < 1e-6, "{got:?} vs {exact:?}");
        }
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for k in -20..20 {
            let a = k as f64 * 0.77;
            let w = wrap_angle(a);
            assert!(w > -std::f64::consts::PI && w <= std::f64::consts::PI);
            assert!(
                ((a - w) / std::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }
}
