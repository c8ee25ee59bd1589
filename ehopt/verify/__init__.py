"""Verification of Lyapunov claims: sampling, worst-case search and sound interval
branch-and-bound (see docs/verification.md)."""

from .check import LEVELS, VerificationResult, verify_claim
from .claims import Claim, Problem, claim_from_dict, load_claim
from .interval import IntervalFunction

__all__ = ["LEVELS", "VerificationResult", "verify_claim", "Claim", "Problem", "claim_from_dict",
           "load_claim", "IntervalFunction"]
