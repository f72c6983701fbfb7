//! L-BFGS (argmin's `LBFGS` with a Moré–Thuente line search) on a function that returns its
//! value and gradient together; the best finite point seen is kept, so an optimiser failure
//! late in a run never loses progress.

use std::sync::Mutex;

use argmin::core::{CostFunction, Executor, Gradient};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;

use crate::error::PilcoError;

/// A point with its value and gradient.
type Cached = Option<(Vec<f64>, f64, Vec<f64>)>;

type ValGrad<'a> = dyn Fn(&[f64]) -> Result<(f64, Vec<f64>), PilcoError> + Sync + 'a;

struct Problem<'a> {
    f: &'a ValGrad<'a>,
    cache: Mutex<Cached>,
    best: &'a Mutex<Option<(Vec<f64>, f64)>>,
    evals: &'a Mutex<usize>,
}

impl Problem<'_> {
    fn eval(&self, p: &[f64]) -> Result<(f64, Vec<f64>), argmin::core::Error> {
        if let Ok(c) = self.cache.lock() {
            if let Some((x, v, g)) = c.as_ref() {
                if x.as_slice() == p {
                    return Ok((*v, g.clone()));
                }
            }
        }
        let (v, g) = (self.f)(p).map_err(|e| argmin::core::Error::msg(e.to_string()))?;
        if let Ok(mut n) = self.evals.lock() {
            *n += 1;
        }
        if !v.is_finite() || g.iter().any(|x| !x.is_finite()) {
            return Err(argmin::core::Error::msg("non-finite objective or gradient"));
        }
        if let Ok(mut b) = self.best.lock() {
            if b.as_ref().is_none_or(|(_, bv)| v < *bv) {
                *b = Some((p.to_vec(), v));
            }
        }
        if let Ok(mut c) = self.cache.lock() {
            *c = Some((p.to_vec(), v, g.clone()));
        }
        Ok((v, g))
    }
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        Ok(self.eval(p)?.0)
    }
}

impl Gradient for Problem<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, p: &Vec<f64>) -> Result<Vec<f64>, argmin::core::Error> {
        Ok(self.eval(p)?.1)
    }
}

/// The result of [`minimize`].
#[derive(Debug, Clone)]
pub struct Minimum {
    /// The best parameters seen.
    pub x: Vec<f64>,
    /// The objective there.
    pub value: f64,
    /// Objective evaluations.
    pub evals: usize,
    /// Why argmin stopped early, if it failed (the best point is still returned).
    pub warning: Option<String>,
}

/// Minimise `f` (value and gradient) from `x0` with L-BFGS (memory 10) for at most `iters`
/// iterations. The starting point must give a finite value and gradient.
pub fn minimize(f: &ValGrad<'_>, x0: Vec<f64>, iters: u64) -> Result<Minimum, PilcoError> {
    let best = Mutex::new(None);
    let evals = Mutex::new(0);
    let problem = Problem {
        f,
        cache: Mutex::new(None),
        best: &best,
        evals: &evals,
    };
    problem
        .eval(&x0)
        .map_err(|e| PilcoError::Optimizer(format!("at the starting point: {e}")))?;
    let solver = LBFGS::new(MoreThuenteLineSearch::new(), 10)
        .with_tolerance_grad(1e-9)
        .and_then(|s| s.with_tolerance_cost(1e-12))
        .map_err(|e| PilcoError::Optimizer(e.to_string()))?;
    let warning = match Executor::new(problem, solver)
        .configure(|s| s.param(x0).max_iters(iters))
        .run()
    {
        Ok(_) => None,
        Err(e) => Some(e.to_string()),
    };
    let evals = evals.lock().map(|n| *n).unwrap_or(0);
    let best = best.lock().ok().and_then(|b| b.clone());
    match best {
        Some((x, value)) => Ok(Minimum {
            x,
            value,
            evals,
            warning,
        }),
        None => Err(PilcoError::Optimizer("no finite point".into())),
    }
}
