"""slipgen: gaits of compliant legged templates, from a Lagrangian to Floquet multipliers."""
__version__ = "0.1.0"
