//! Any trained policy on a benchmark suite, in parallel.

use std::sync::Mutex;

use super::benchmark::{run_suite_with, SuiteConfig, SuiteReport};
use super::DriveEnv;
use crate::eval::{Agent, PolicyAgent};
use crate::policy::Policy;
use crate::Result;

/// Runs `policy` on the suite of `cfg`, reported under `name`.
///
/// Each worker thread drives its own clone, so the policy need only be
/// `Clone + Send` — a trained [`NetworkPolicy`](crate::policy::NetworkPolicy),
/// whose burn modules are not `Sync`, evaluates in parallel as it is.
///
/// ```no_run
/// use uail::drive::benchmark::{Suite, SuiteConfig};
/// use uail::drive::run_suite_policy;
/// use uail::policy::NetworkPolicy;
///
/// let policy = NetworkPolicy::load("model")?;
/// let config = SuiteConfig { suite: Suite::Intersections, episodes: 24, ..SuiteConfig::default() };
/// let report = run_suite_policy(&config, "my model", &policy)?;
/// println!("success {:.2}", report.report.summary.success_rate);
/// # Ok::<(), uail::Error>(())
/// ```
pub fn run_suite_policy<P>(cfg: &SuiteConfig, name: &str, policy: &P) -> Result<SuiteReport>
where
    P: Policy + Clone + Send + 'static,
{
    let shared = Mutex::new(policy.clone());
    run_suite_with(cfg, name, || {
        // A worker that panicked while cloning leaves a usable policy behind:
        // cloning never mutates it.
        let policy = match shared.lock() {
            Ok(guard) => guard.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        };
        Box::new(PolicyAgent(policy)) as Box<dyn Agent<DriveEnv> + Send>
    })
}
