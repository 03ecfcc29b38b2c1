//! The one error type of the control core.
//!
//! Every fallible operation in `bws-control` returns [`ControlError`]; each variant names
//! the parameter or condition that failed so that a caller can show it to a user as is.

use thiserror::Error;

/// What went wrong in the control core.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ControlError {
    /// A scalar parameter is out of its allowed range (or not finite).
    #[error("invalid {name} = {value}: {reason}")]
    InvalidParameter {
        /// The parameter's name as a user sees it (`rho`, `dt_s`, ...).
        name: &'static str,
        /// The offending value.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// A record given to the identification is unusable (the message says what and where).
    #[error("identification data: {0}")]
    InvalidData(String),
    /// A polynomial or transfer function is unusable (zero, non-finite, wrong degree).
    #[error("invalid {what}: {reason}")]
    InvalidModel {
        /// What the model is (`plant`, `controller denominator`, ...).
        what: &'static str,
        /// Why it is rejected.
        reason: String,
    },
    /// The plant is not strictly proper: the 2-DOF procedure needs deg b < deg a.
    #[error("plant is not strictly proper: deg b = {num_degree} must be < deg a = {den_degree}")]
    ImproperPlant {
        /// Degree of the numerator b(s).
        num_degree: usize,
        /// Degree of the denominator a(s).
        den_degree: usize,
    },
    /// A polynomial given for spectral factorization is not even.
    #[error(
        "polynomial is not even (f(-s) != f(s)): odd coefficient {index} is {ratio:.3e} of \
     the largest"
    )]
    NotEven {
        /// Index (power of s) of the worst odd coefficient.
        index: usize,
        /// Its magnitude relative to the largest coefficient.
        ratio: f64,
    },
    /// The even polynomial has a root on the imaginary axis, so no Hurwitz factor exists.
    #[error("polynomial has a root on the imaginary axis at {re:+.6e} {im:+.6e}j: no stable spectral factor")]
    RootOnImaginaryAxis {
        /// Real part of the root.
        re: f64,
        /// Imaginary part of the root.
        im: f64,
    },
    /// The even polynomial is negative somewhere on the imaginary axis (wrong leading sign).
    #[error("polynomial cannot be written as g(-s)g(s): {0}")]
    NotFactorable(&'static str),
    /// The Diophantine equation a p + b q = d has no unique solution (a and b share a root).
    #[error(
        "Diophantine equation a p + b q = d is singular: a(s) and b(s) are not coprime (or \
     s*a and b share the root at 0)"
    )]
    SingularDiophantine,
    /// The root finder did not converge.
    #[error("polynomial root finder did not converge for degree {degree}")]
    RootsDidNotConverge {
        /// Degree of the polynomial.
        degree: usize,
    },
    /// The sample time is too large for the dynamics it must represent.
    #[error("sample time dt = {dt_s} s is too large: {reason}")]
    SampleTimeTooLarge {
        /// The rejected sample time.
        dt_s: f64,
        /// Why (which mode is above Nyquist, or which loop goes unstable).
        reason: String,
    },
    /// A controller of this order does not fit the fixed-size real-time realization.
    #[error("controller order {order} exceeds the supported maximum {max}")]
    OrderTooHigh {
        /// The requested order.
        order: usize,
        /// [`crate::MAX_CONTROLLER_ORDER`].
        max: usize,
    },
    /// A closed loop that should be stable is not.
    #[error("closed loop is unstable: pole at {re:+.6e} {im:+.6e}j")]
    UnstableClosedLoop {
        /// Real part of the worst pole.
        re: f64,
        /// Imaginary part of the worst pole.
        im: f64,
    },
    /// Tuning targets that no parameter value in the search range reaches.
    #[error("targets cannot be met: {0}")]
    TargetsUnreachable(String),
    /// A signal or simulation setting is inconsistent.
    #[error("invalid simulation: {0}")]
    InvalidSimulation(String),
}

/// Result alias for the control core.
pub type Result<T> = std::result::Result<T, ControlError>;

/// Checks that `value` is finite and strictly positive.
pub fn positive(name: &'static str, value: f64) -> Result<f64> {
    if !value.is_finite() {
        return Err(ControlError::InvalidParameter {
            name,
            value,
            reason: "must be finite",
        });
    }
    if value <= 0.0 {
        return Err(ControlError::InvalidParameter {
            name,
            value,
            reason: "must be > 0",
        });
    }
    Ok(value)
}

/// Checks that `value` is finite and not negative.
pub fn non_negative(name: &'static str, value: f64) -> Result<f64> {
    if !value.is_finite() {
        return Err(ControlError::InvalidParameter {
            name,
            value,
            reason: "must be finite",
        });
    }
    if value < 0.0 {
        return Err(ControlError::InvalidParameter {
            name,
            value,
            reason: "must be >= 0",
        });
    }
    Ok(value)
}

/// Checks that `value` is finite.
pub fn finite(name: &'static str, value: f64) -> Result<f64> {
    if !value.is_finite() {
        return Err(ControlError::InvalidParameter {
            name,
            value,
            reason: "must be finite",
        });
    }
    Ok(value)
}
