"""lerobot plugin: importing it installs ved-data's reading fixes (`ved_data.export.lerobot_reading`).

For processes ved-data does not start itself, through lerobot's own plugin flag::

    lerobot-train --dataset.discover_packages_path=ved_data.export.lerobot_plugin --dataset.repo_id=...

(any `--<section>.discover_packages_path` works; lerobot imports the package before parsing the
rest of the command line). In your own script, call `ved_data.export.lerobot_reading.install()`.
"""

from ved_data.export.lerobot_reading import install

FIXES = install()
