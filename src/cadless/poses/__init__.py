"""Where camera poses come from: robot kinematics + hand-eye, RGB-D odometry, refinement."""
