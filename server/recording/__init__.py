"""Recording console runs to MCAP files (docs/recording.md), reading them back, replay.

Modules: ``channels`` (topics and schemas), ``writer`` (the writer thread), ``recorder``
(what a console run records), ``reader`` (complete and crash-truncated files, repair),
``review`` (the dashboard's timeline), ``replay`` and ``playback``, ``cli``. Nothing is
imported here, so the command line's help stays light.
"""
