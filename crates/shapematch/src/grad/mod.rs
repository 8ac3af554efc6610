//! Derivatives of the alignment's outputs, for automatic differentiation
//! (derivations/gradients.md): the RMSD's gradient in both point sets and the weights, from
//! each item's fit alone.

mod rmsd;

pub use rmsd::{rmsd_gradient, Gradients, RmsdFits};
