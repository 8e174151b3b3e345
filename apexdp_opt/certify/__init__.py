"""Certificates (MODEL.md §8): a proven interval around the optimum of one discrete problem, and a
checker that re-verifies it from the inputs. Imports no solver.

The problem certified is the exact §5/§7 problem whose coefficients are the float64 numbers of the
conic build (formulations/conic.py) at the certificate's speed unit: its rows with r = sqrt(b) and
t_k = (h_k/2)² / (r_i + r_j) exactly (h_k = 2 sqrt(2 d_k / unit) as the build rounds it), the power
row on that exact t. Its convex relaxation is the conic problem itself.

- Lower side of P_time (upper side of P_max): weak duality with any y in K*, over a box that holds
  at an optimum: `qᵀx* ≥ -hᵀy + Σ_j min(r_j lo_j, r_j hi_j)`, r = q + Aᵀy.
- Upper side of P_time (lower side of P_max): a profile that meets every exact row, checked in
  interval arithmetic.

Rounding: every elementary operation is done in float64 and widened outward by one ulp
(`np.nextafter`), which contains the exact result of a round-to-nearest operation, subnormals
included; sums of many terms use the γ_n bound of Higham (Accuracy and Stability, §3.1) or
`math.fsum` (correctly rounded) and one more ulp. Measured against exact rational arithmetic in
tests/test_certify.py.
"""
from __future__ import annotations

from .bounds import box, dual_bound, dual_cone_violation, project_dual, speed_envelope
from .feasible import SHRINK, Feasibility, check_profile, shrink_to_feasible
from .file import FORMAT, CertificateError, Verdict, document, fingerprint, problem_of, read, roles, verify, write
from .interval import Iv, matvec, slack
from .proof import CERTIFY_WIDTH, Certificate, dp_value, gap_interval, prove, proven_bounds

__all__ = ["CERTIFY_WIDTH", "FORMAT", "SHRINK", "Certificate", "CertificateError", "Feasibility", "Iv", "Verdict",
           "box", "check_profile", "dp_value", "gap_interval",
           "document", "dual_bound", "dual_cone_violation", "fingerprint", "matvec",
           "problem_of", "project_dual", "prove", "proven_bounds", "read", "roles", "shrink_to_feasible", "slack",
           "speed_envelope", "verify", "write"]
