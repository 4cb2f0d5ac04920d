"""Parameter studies: a grid of settings, each a Monte Carlo of batched runs, on Dask or in process.

The modules, by what they import:

* :mod:`.grid` turns ``FIELD=V1,V2,...`` into typed values and the settings of their product,
  validated like a single run's options (no MuJoCo run, no Dask);
* :mod:`.tasks` is the work itself: a block of one setting's runs simulated as one batch (MuJoCo),
  and the exact summary of a setting from its blocks (numpy); workers import only this;
* :mod:`.engine` runs those tasks on a Dask cluster (local, or an existing one by address) or in
  this process, with progress and faults handled;
* :mod:`.results` keeps the tidy table of finished settings in a Parquet file (pyarrow), complete
  at every moment, and reads it back for ``--resume``.

The Rerun recording of a sweep is :mod:`accfb_mujoco.recording.sweep`; the command is
:mod:`accfb_mujoco.cli.sweep`.
"""
