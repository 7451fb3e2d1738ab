//! The paper's ball-paddle system (Section V): the simulated world, the faulty analytic
//! model, the controller (Eq. 14) and episodes of it in the simulator.

pub mod analytic;
pub mod controller;
pub mod dual;
pub mod episodes;
pub mod model;
pub mod second_order;
pub mod sim;
pub mod tasks;
