//! What the optimizer and the sampler's guidance ask of a venue: a signed distance and its
//! gradient at a point ([`crate::world::SdfGrid`] is the venue's; tests use analytic ones).

use nalgebra::Vector3;

/// A signed distance field: positive outside the obstacles, negative inside (m).
pub trait DistanceField: std::fmt::Debug + Send + Sync {
    /// The distance at `p` and its gradient.
    fn value_grad(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>);

    /// The distance at `p`.
    fn value(&self, p: &Vector3<f64>) -> f64 {
        self.value_grad(p).0
    }
}
