//! Geometry on organized RGB-D clouds: pure functions and structs, f32 clouds, nalgebra.
