//! Controller design methods. Each returns a typed error with the reason when
//! the specification cannot be met, never NaN gains.

pub mod afopi;
pub mod flat_fo_pi;
pub mod fo_kc;
pub mod fopid_point;
pub mod integer;
pub mod relay_fopid;

pub use afopi::{AfopiDesign, AfopiSpec, afopi};
pub use flat_fo_pi::{FlatFoPiDesign, flat_fo_pi};
pub use fo_kc::{ControllerDerivative, FoKcDesign, FoKcSpec, fo_kc};
pub use fopid_point::{fopid_at_point, fopid_family, loop_phase_slope};
pub use integer::{PidType, astrom_hagglund_pi, astrom_hagglund_pid, simc, ziegler_nichols};
pub use relay_fopid::{Relaxation, RelayFopidDesign, RelayFopidSpec, relay_fopid};
