"""Impact surface: a mass-spring-damper under the hip, or an exact rigid floor.

Floor mass M_f = A rho t (contact area, foam density, thickness) and damping
C_f = 2 zeta sqrt(K_f M_f) (Lau et al. 2022, Sec. 2.2; stiffness from Laing et
al. 2006, Table 2). A rigid floor holds the floor degree of freedom at zero;
its mass and stiffness are set to 1 so that no inf reaches a gradient.
"""

import jax.numpy as jnp


def properties(stiffness_N_per_m, thickness_m, density_kg_per_m3, area_m2, rigid):
    """(M_f in kg, K_f in N/m), with placeholders of 1 where rigid. The damping
    C_f = 2 zeta sqrt(K_f M_f) is formed by the integrator from the ratio."""
    mass = jnp.where(rigid, 1.0, area_m2 * density_kg_per_m3 * thickness_m)
    return mass, jnp.where(rigid, 1.0, stiffness_N_per_m)


def damping_N_s_per_m(stiffness_N_per_m, mass_kg, damping_ratio):
    return 2.0 * damping_ratio * jnp.sqrt(stiffness_N_per_m * mass_kg)
