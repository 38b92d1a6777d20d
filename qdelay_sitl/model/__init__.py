"""The vehicle model shared by every side: state layout, rotations, airframe and mixer (eq 4), and the
6-DoF rigid-body dynamics that the plant process and the in-process runner both integrate."""
