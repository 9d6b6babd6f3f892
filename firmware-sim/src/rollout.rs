//! Stepping a plant from outside: a given initial state and an action sequence → the state trajectory.
