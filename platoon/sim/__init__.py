"""The simulator, in layers; each imports only those below it (import-linter's second contract):

- ``main``: ``platoon-sim`` and ``platoon-compare``;
- ``analysis``: the linearised platoon's frequency-domain string stability, and the
  identification of a simulated car's calibration (it runs the in-process backend);
- ``backends``: the lockstep driver and its two hosts, agent cores in this process or one agent
  process per car over Zenoh and the simulator's CAN transport;
- ``world``: the world both backends step, and the sensors that read the scene;
- ``outputs``: the per-step record, ``run.mcap``, the run's result and summary, run folders,
  figures, and what a live watcher is told;
- ``config``: the run's configuration and its faults;
- ``scene``: roads, traffic, drivers, the leader's profiles, the scenario registry;
- ``car``: the simulated car alone: its plant, its own sensors, its driver and AEB after a
  kit time-out.
"""
