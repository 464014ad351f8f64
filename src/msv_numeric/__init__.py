"""Numerical plumbing shared by the vessel models, the solvers and the message codecs, below all of them:
CasADi functions and solvers called on preallocated numpy buffers (:mod:`msv_numeric.fastcall`)."""
