//! Task rewards and terminations, on observations, in `f32`: the same functions for the simulator's episodes
//! and the planner's imagined ones.
