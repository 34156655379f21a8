"""ferrofem: rigid magnetic particles in a nearly incompressible neo-Hookean matrix.

Reference: P. Cremer, H. Löwen, A. M. Menzel, "Superelastic stress-strain behavior in
ferrogels of different types of magneto-elastic coupling", PCCP 18, 26670 (2016).

Units (paper Sec. II): lengths in the particle radius R, energies in E R³, forces in
F0 = E R², moments in m0 = R³ √(4πE/μ0), fields in B0 = √(μ0 E/4π).
"""

__version__ = "0.1.0"
