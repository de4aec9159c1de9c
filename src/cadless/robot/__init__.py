"""Robot frames, kinematics, exporters and execution backends."""
