"""dea-fenicsx: topology optimization of dielectric elastomer actuator electrodes in FEniCSx.

Modules (one concept each; import what you need, nothing heavy is imported here):
``scene`` (TOML scenes), ``geometry`` (plate meshes), ``kinematics`` (ANCF and Lagrange
plates in UFL), ``material`` (DE free energy), ``electrode`` (level set and Heaviside),
``model`` (energy, residual, tangent), ``solvers`` (Newton and stepping), ``analysis``
(static analysis of a scene), ``results`` (exchange format), ``figures`` (pyvista),
``reference_solver`` (independent NumPy ANCF code), ``cli`` (the ``dea-fenicsx`` command).
"""

__version__ = "0.1.0"
