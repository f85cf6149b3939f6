"""Light field in, per-layer attenuation masks out: the model, projectors, solvers and plan.

Importing the package sets OpenMP's passive wait policy for numba's thread pool unless the
environment sets one (:func:`optimize.threads.configure_wait_policy`): on a busy machine idle
pool threads must sleep, not spin.
"""

from optimize.threads import configure_wait_policy

configure_wait_policy()
