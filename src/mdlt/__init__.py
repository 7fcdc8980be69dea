"""mdlt: Music to Dance as Language Translation, for a UR3 robot arm.

Importing mdlt (or any module of it) changes nothing in the process: the settings a run wants
(`mdlt.workers.configure_process`) are applied by the `mdlt` command and the stages, before any work.
"""

__version__ = "0.1.0"
