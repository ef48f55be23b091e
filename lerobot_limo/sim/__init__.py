"""The synthetic-world simulator (layer 2, beside ``converters/``): procedural terrain, a teleoperator-like
expert, fisheye rendering and simulated elevation mapping, plus writers that record a drive as a GrandTour
mission (ROS1 bags, the Hugging Face zarr layout) with its ground truth beside it.

Modules (import what you need; nothing here pulls in the bag writer):

- :mod:`.robot` the synthetic ANYmal: frame names, sensor mounts, cameras, GrandTour topic names;
- :mod:`.world` :class:`WorldConfig`, :class:`SyntheticWorld`, :func:`make_world`;
- :mod:`.expert` the teleop expert (coarse planner + pure pursuit), :func:`drive_expert`;
- :mod:`.render` :class:`HeightfieldRenderer` (camera images of a world);
- :mod:`.elevation` the simulated elevation mapper (what the LiDAR has seen);
- :mod:`.ground_truth` :class:`GroundTruth`: world, trajectory, cameras; saved and loaded as npz + json;
- :mod:`.bags` and :mod:`.zarr_layout` the two recorders; :mod:`.mission` ties everything together
  (:func:`generate_mission`, ``limo-synth``).

A closed-loop environment needs only ``world``, ``render`` and :mod:`lerobot_limo.camera`.
"""
