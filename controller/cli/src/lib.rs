//! What the `controller` binary needs that links the emulated drives: the whole run on a modelled
//! bus in virtual time (`modelled_run`: `controller sim --bus-model`, the integration
//! tests). The controller library itself drives real or emulated drives only over a bus.

pub mod modelled_run;

/// The boot's machine on the modelled bus (it needs the emulated drives, so its tests live here).
#[cfg(test)]
mod boot_tests;
