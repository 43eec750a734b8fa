"""Shared structures and low-level I/O, under every other layer: it imports none of them but the numpy
``core.polyline`` that ``lanes`` measures with.

* types: ``structures`` (``SensorBatch``, ``LFPBatch``, ``LFPOutput``, ...), ``label_classes`` (the torch-free
  ``Signal`` / ``Agent`` enums), ``lanes`` (lane resampling), ``ego`` (the ego box), ``infractions`` (the
  leaderboard's infraction kinds and penalties);
* I/O and process plumbing: ``atomic`` (atomic writes), ``checkpoint_io`` (``AtomicCheckpointIO``),
  ``folder_lock`` (output-folder locks), ``trusted`` (which classes a checkpoint may name, and the class paths
  moved since it was written), ``worker_lifetime`` (workers that end with their parent), ``progress``,
  ``extras`` (optional extras and their ``pip install`` line).
"""
