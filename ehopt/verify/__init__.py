"""Verification of Lyapunov claims: sampling, worst-case search and sound interval
branch-and-bound (see docs/verification.md). Names are imported on first use
(:mod:`ehopt.lazy`)."""

from ..lazy import exports

__all__ = ["LEVELS", "VerificationResult", "verify_claim", "Claim", "Problem", "claim_from_dict",
           "load_claim", "IntervalFunction"]

__getattr__, __dir__ = exports(__name__, {
    "LEVELS": ".check", "VerificationResult": ".check", "verify_claim": ".check",
    "Claim": ".claims", "Problem": ".claims", "claim_from_dict": ".claims",
    "load_claim": ".claims", "IntervalFunction": ".interval",
})
