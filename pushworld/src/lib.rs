//! Box2D-faithful 2-D rigid-body simulation of the robot-pushing task.
