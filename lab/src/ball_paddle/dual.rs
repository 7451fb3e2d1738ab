//! Forward-mode dual numbers over `N` variables: the derivatives of the controller's
//! analytic parts (Eq. 15, the landing point, the constraints), for the host fast path.

use std::ops::{Add, Mul, Neg, Sub};

/// A value and its gradient with respect to `N` variables.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct D<const N: usize> {
    /// The value.
    pub v: f64,
    /// Its partial derivatives.
    pub d: [f64; N],
}

impl<const N: usize> D<N> {
    /// A constant.
    pub fn c(v: f64) -> Self {
        D { v, d: [0.0; N] }
    }
    /// Variable number `i`.
    pub fn var(v: f64, i: usize) -> Self {
        let mut d = [0.0; N];
        d[i] = 1.0;
        D { v, d }
    }
    fn map(self, v: f64, dv: f64) -> Self {
        D {
            v,
            d: self.d.map(|x| x * dv),
        }
    }
    /// sin.
    pub fn sin(self) -> Self {
        self.map(self.v.sin(), self.v.cos())
    }
    /// cos.
    pub fn cos(self) -> Self {
        self.map(self.v.cos(), -self.v.sin())
    }
    /// sqrt.
    pub fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        self.map(s, 0.5 / s)
    }
    /// `max(self, lo)`, with zero derivative where the bound acts (as candle's clamp).
    pub fn at_least(self, lo: f64) -> Self {
        if self.v > lo { self } else { D::c(lo) }
    }
}

impl<const N: usize> Add for D<N> {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        let mut d = self.d;
        for (a, b) in d.iter_mut().zip(o.d) {
            *a += b;
        }
        D { v: self.v + o.v, d }
    }
}

impl<const N: usize> Sub for D<N> {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        self + (-o)
    }
}

impl<const N: usize> Neg for D<N> {
    type Output = Self;
    fn neg(self) -> Self {
        D {
            v: -self.v,
            d: self.d.map(|x| -x),
        }
    }
}

impl<const N: usize> Mul for D<N> {
    type Output = Self;
    fn mul(self, o: Self) -> Self {
        let mut d = [0.0; N];
        for (k, x) in d.iter_mut().enumerate() {
            *x = self.d[k] * o.v + self.v * o.d[k];
        }
        D { v: self.v * o.v, d }
    }
}

impl<const N: usize> Mul<f64> for D<N> {
    type Output = Self;
    fn mul(self, k: f64) -> Self {
        D {
            v: self.v * k,
            d: self.d.map(|x| x * k),
        }
    }
}

impl<const N: usize> Add<f64> for D<N> {
    type Output = Self;
    fn add(self, k: f64) -> Self {
        D {
            v: self.v + k,
            ..self
        }
    }
}

/// A value with its gradient and Hessian in `N` variables (second-order forward mode):
/// the exact second derivatives of the analytic parts, for the SQP controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct D2<const N: usize> {
    /// The value.
    pub v: f64,
    /// Its gradient.
    pub d: [f64; N],
    /// Its Hessian (symmetric, row-major).
    pub h: [[f64; N]; N],
}

impl<const N: usize> D2<N> {
    /// A constant.
    pub fn c(v: f64) -> Self {
        D2 {
            v,
            d: [0.0; N],
            h: [[0.0; N]; N],
        }
    }
    /// Variable number `i`.
    pub fn var(v: f64, i: usize) -> Self {
        let mut x = Self::c(v);
        x.d[i] = 1.0;
        x
    }
    /// `f(self)` from `f`, `f'` and `f''` at the value (the chain rule to second order).
    fn map(self, f0: f64, f1: f64, f2: f64) -> Self {
        let mut h = self.h;
        for (i, row) in h.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = f1 * *x + f2 * self.d[i] * self.d[j];
            }
        }
        D2 {
            v: f0,
            d: self.d.map(|x| f1 * x),
            h,
        }
    }
    /// sin.
    pub fn sin(self) -> Self {
        let (s, c) = self.v.sin_cos();
        self.map(s, c, -s)
    }
    /// cos.
    pub fn cos(self) -> Self {
        let (s, c) = self.v.sin_cos();
        self.map(c, -s, -c)
    }
    /// sqrt.
    pub fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        self.map(s, 0.5 / s, -0.25 / (s * s * s))
    }
    /// `max(self, lo)`, with zero derivatives where the bound acts (as [`D::at_least`]).
    pub fn at_least(self, lo: f64) -> Self {
        if self.v > lo { self } else { D2::c(lo) }
    }
}

impl<const N: usize> Add for D2<N> {
    type Output = Self;
    fn add(mut self, o: Self) -> Self {
        self.v += o.v;
        for i in 0..N {
            self.d[i] += o.d[i];
            for j in 0..N {
                self.h[i][j] += o.h[i][j];
            }
        }
        self
    }
}

impl<const N: usize> Sub for D2<N> {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        self + (-o)
    }
}

impl<const N: usize> Neg for D2<N> {
    type Output = Self;
    fn neg(self) -> Self {
        self * -1.0
    }
}

impl<const N: usize> Mul for D2<N> {
    type Output = Self;
    fn mul(self, o: Self) -> Self {
        let mut x = Self::c(self.v * o.v);
        for i in 0..N {
            x.d[i] = self.d[i] * o.v + self.v * o.d[i];
            for j in 0..N {
                x.h[i][j] = self.h[i][j] * o.v
                    + self.v * o.h[i][j]
                    + self.d[i] * o.d[j]
                    + o.d[i] * self.d[j];
            }
        }
        x
    }
}

impl<const N: usize> Mul<f64> for D2<N> {
    type Output = Self;
    fn mul(self, k: f64) -> Self {
        D2 {
            v: self.v * k,
            d: self.d.map(|x| x * k),
            h: self.h.map(|r| r.map(|x| x * k)),
        }
    }
}

impl<const N: usize> Add<f64> for D2<N> {
    type Output = Self;
    fn add(self, k: f64) -> Self {
        D2 {
            v: self.v + k,
            ..self
        }
    }
}
