"""sbi-manifold: amortised neural ratio estimation for parameters on Riemannian manifolds.

Subpackages: ``manifolds`` (Euclidean, Sphere, Quaternion, Product) and ``distributions``
(priors on them); inference, diagnostics and networks build on these.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
