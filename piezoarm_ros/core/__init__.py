"""The model core of piezoarm_ros: numpy/scipy/yaml only, no ROS.

Modules, by topic:

- :mod:`.elements` -- the frame element (Eq. 1), the direction-cosine matrix ``[L]`` and the
  revolute-joint spring (Eq. 5);
- :mod:`.section` -- the piezo-layer composite section: ``D`` (Eq. 2), ``EI`` (Eq. 3), ``c_p`` (Eq. 4);
- :mod:`.structure` -- nodes, elements, joints and masses assembled into global ``K``, ``M``;
  constraint removal and static condensation of massless DOFs;
- :mod:`.arm` -- the NASA two-link testbed built from a configuration, in the paper's numbering;
- :mod:`.statespace` -- modal analysis, the state space (Eq. 6) and exact stepping (Eq. 8);
- :mod:`.lqr` -- the LQR (Eq. 7), continuous and discrete, and the closed loop (Eq. 9);
- :mod:`.simulate` -- closed-loop simulations (continuous and sampled) and their summary;
- :mod:`.config` -- the YAML configuration with its schema.
"""
