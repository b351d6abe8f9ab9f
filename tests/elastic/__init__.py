"""An independent axisymmetric elastic reference for the simulator's contact physics.

Written apart from ``sim/`` (numpy and scipy only; it imports nothing of ``sim``, ``feedback``
or ``app``), so the simulator can be checked against it:

- :mod:`tests.elastic.axisym`: the finite-element core (bilinear quads in (r, z), selective
  reduced integration for near-incompressible tissue, sparse direct solve);
- :mod:`tests.elastic.cell`: one taxel cell of an array (rigid pillar in a Winkler annulus,
  tissue layer, rigid probe): the force ratio, ``cell_solution``;
- :mod:`tests.elastic.inclusion`: a layer with a buried inclusion (or any axisymmetric modulus
  field) on a rigid face: the face pressure and its contrast, ``layer_with_inclusion``;
- :mod:`tests.elastic.tables`: prints the measured tables (``python -m tests.elastic.tables``).
"""
