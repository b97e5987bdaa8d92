"""Regenerate the finger artefacts ``models/finger.xml`` and ``models/finger_data.npz``
(:mod:`infoctl.scenarios.finger.build`).

Usage::

    .venv/bin/python scripts/build_finger.py --out models/finger_data.npz --seed 0
    .venv/bin/python scripts/build_finger.py --check .   # every shipped artefact against a rebuild
"""

from infoctl.scenarios.finger.build import main

if __name__ == "__main__":
    main()
