"""float64 by default: the integrator's stiff floor mode and the fitting's
finite-difference checks both need it. float32 is an opt-in per call."""

import jax

jax.config.update("jax_enable_x64", True)
