//! The simulator as a Python class: `shapematch._core.World` (2D or 3D, f64 state).

use crate::error::py_err;
use numpy::{
    IntoPyArray, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use shapematch::alloc::with_capacity;
use shapematch::sim::{self, BodyDesc, Mode, Plasticity, RotationMethod, SimError, WorldParams};
use shapematch::Vector;
use std::time::{Duration, Instant};

/// How long a call to `step` runs without the GIL before it checks for signals (Ctrl-C).
const SIGNAL_CHECK: Duration = Duration::from_millis(5);

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<World>()?;
    m.add_function(wrap_pyfunction!(grid_clusters, m)?)?;
    Ok(())
}

enum Inner {
    D2(sim::World<2>),
    D3(sim::World<3>),
}

/// Dispatch on the dimension: `with_world!(self, w => expr)` with `w` the typed world and
/// `D` the dimension as a const.
macro_rules! with_world {
    ($s:expr, $w:ident, $D:ident => $body:expr) => {
        match &mut $s.inner {
            Inner::D2($w) => {
                const $D: usize = 2;
                $body
            }
            Inner::D3($w) => {
                const $D: usize = 3;
                $body
            }
        }
    };
}

/// Rows of a `(n, d)` float64 array as `[f64; D]`.
fn rows<const D: usize>(a: &PyReadonlyArrayDyn<'_, f64>, what: &str) -> PyResult<Vec<[f64; D]>> {
    let shape = a.shape();
    if shape.len() != 2 || shape[1] != D {
        return Err(PyValueError::new_err(format!(
            "{what} must have shape (n, {D}), got {shape:?}"
        )));
    }
    let v = a.as_array();
    let mut out = with_capacity(shape[0]).map_err(py_err)?;
    out.extend(v.rows().into_iter().map(|r| core::array::from_fn(|k| r[k])));
    Ok(out)
}

/// Clusters given flat (`members[starts[k]..starts[k + 1]]` is cluster `k`) as lists,
/// allocated fallibly: PyO3's conversion of a list of lists would abort on a full memory.
fn cluster_lists(
    members: &numpy::ndarray::ArrayView1<'_, i64>,
    starts: &numpy::ndarray::ArrayView1<'_, i64>,
) -> PyResult<Vec<Vec<usize>>> {
    let index = |v: i64| {
        usize::try_from(v).map_err(|_| PyValueError::new_err(format!("clusters: bad index {v}")))
    };
    let k = starts.len().saturating_sub(1);
    let mut out = with_capacity(k).map_err(py_err)?;
    for c in 0..k {
        let (lo, hi) = (index(starts[c])?, index(starts[c + 1])?);
        if lo > hi || hi > members.len() {
            return Err(PyValueError::new_err(format!(
                "clusters: bad bounds {lo}..{hi} of {}",
                members.len()
            )));
        }
        let mut list = with_capacity(hi - lo).map_err(py_err)?;
        for &i in members.slice(numpy::ndarray::s![lo..hi]) {
            list.push(index(i)?);
        }
        out.push(list);
    }
    Ok(out)
}

/// `(n, d)` values as a NumPy array, allocated fallibly (an abort on a full memory would take
/// the interpreter with it).
fn to_array<'py, const D: usize>(
    py: Python<'py>,
    v: &[Vector<f64, D>],
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let mut flat = with_capacity(v.len().saturating_mul(D)).map_err(py_err)?;
    flat.extend(v.iter().flat_map(|x| x.0));
    flat.into_pyarray(py).reshape(vec![v.len(), D])
}

fn fixed<const D: usize>(v: Option<Vec<f64>>, what: &str) -> PyResult<Option<[f64; D]>> {
    v.map(|v| vector::<D>(v, what)).transpose()
}

fn vector<const D: usize>(v: Vec<f64>, what: &str) -> PyResult<[f64; D]> {
    <[f64; D]>::try_from(v.as_slice())
        .map_err(|_| PyValueError::new_err(format!("{what} needs {D} values, got {}", v.len())))
}

/// A world of shape-matching bodies (see `shapematch.sim`).
#[pyclass(module = "shapematch._core")]
pub struct World {
    inner: Inner,
}

#[pymethods]
impl World {
    #[new]
    #[pyo3(signature = (dim, gravity=None, ground=None, walls=None, restitution=0.0, friction=0.0, contact_radius=None))]
    fn new(
        dim: usize,
        gravity: Option<Vec<f64>>,
        ground: Option<f64>,
        walls: Option<(Vec<f64>, Vec<f64>)>,
        restitution: f64,
        friction: f64,
        contact_radius: Option<f64>,
    ) -> PyResult<Self> {
        fn params<const D: usize>(
            gravity: Option<Vec<f64>>,
            ground: Option<f64>,
            walls: Option<(Vec<f64>, Vec<f64>)>,
            restitution: f64,
            friction: f64,
            contact_radius: Option<f64>,
        ) -> PyResult<WorldParams<D>> {
            let walls = match walls {
                None => None,
                Some((lo, hi)) => Some((vector::<D>(lo, "walls")?, vector::<D>(hi, "walls")?)),
            };
            Ok(WorldParams {
                gravity: fixed::<D>(gravity, "gravity")?.unwrap_or([0.0; D]),
                ground,
                walls,
                restitution,
                friction,
                contact_radius,
            })
        }
        let inner = match dim {
            2 => Inner::D2(
                sim::World::new(params::<2>(
                    gravity,
                    ground,
                    walls,
                    restitution,
                    friction,
                    contact_radius,
                )?)
                .map_err(py_err)?,
            ),
            3 => Inner::D3(
                sim::World::new(params::<3>(
                    gravity,
                    ground,
                    walls,
                    restitution,
                    friction,
                    contact_radius,
                )?)
                .map_err(py_err)?,
            ),
            _ => {
                return Err(PyValueError::new_err(format!(
                    "dim must be 2 or 3, got {dim}"
                )))
            }
        };
        Ok(World { inner })
    }

    /// Add a body; returns its index.
    #[pyo3(signature = (positions, velocities, masses, clusters, mode, beta, stiffness, rotation, iterations, plasticity, damping))]
    #[allow(clippy::too_many_arguments)]
    fn add_body(
        &mut self,
        positions: PyReadonlyArrayDyn<'_, f64>,
        velocities: Option<PyReadonlyArrayDyn<'_, f64>>,
        masses: Option<PyReadonlyArray1<'_, f64>>,
        clusters: Option<(PyReadonlyArray1<'_, i64>, PyReadonlyArray1<'_, i64>)>,
        mode: &str,
        beta: f64,
        stiffness: f64,
        rotation: &str,
        iterations: u32,
        plasticity: Option<(f64, f64, f64)>,
        damping: f64,
    ) -> PyResult<usize> {
        let mode = match mode {
            "rigid" => Mode::Rigid,
            "linear" => Mode::Linear { beta },
            "quadratic" => Mode::Quadratic { beta },
            other => {
                return Err(PyValueError::new_err(format!(
                    "mode must be 'rigid', 'linear' or 'quadratic', got {other:?}"
                )))
            }
        };
        let rotation = match rotation {
            "polar" => RotationMethod::Polar,
            "warm" => RotationMethod::WarmStart { iterations },
            other => {
                return Err(PyValueError::new_err(format!(
                    "rotation must be 'polar' or 'warm', got {other:?}"
                )))
            }
        };
        let plasticity = plasticity.map(|(yield_limit, creep, max)| Plasticity {
            yield_limit,
            creep,
            max,
        });
        with_world!(self, w, D => {
            let mut b = BodyDesc::<D>::new(rows::<D>(&positions, "positions")?);
            if let Some(v) = &velocities {
                b.velocities = rows::<D>(v, "velocities")?;
            }
            if let Some(m) = &masses {
                let m = m.as_array();
                b.masses = with_capacity(m.len()).map_err(py_err)?;
                b.masses.extend(m.iter());
            }
            if let Some((members, starts)) = &clusters {
                b.clusters = cluster_lists(&members.as_array(), &starts.as_array())?;
            }
            b.mode = mode;
            b.stiffness = stiffness;
            b.rotation = rotation;
            b.plasticity = plasticity;
            b.damping = damping;
            w.add_body(b).map_err(py_err)
        })
    }

    /// Advance `n` steps of length `h`, with the GIL released; every few milliseconds, between
    /// two steps, it checks for signals, so that Ctrl-C raises `KeyboardInterrupt` with the
    /// world as the last whole step left it.
    #[pyo3(signature = (h, n=1))]
    fn step(&mut self, py: Python<'_>, h: f64, n: usize) -> PyResult<()> {
        fn run<const D: usize>(
            py: Python<'_>,
            w: &mut sim::World<D>,
            h: f64,
            n: usize,
        ) -> PyResult<()>
        where
            shapematch::Mat<f64, D>: shapematch::Decompose<f64, D>,
        {
            let mut done = 0;
            while done < n {
                done += py
                    .detach(|| {
                        let start = Instant::now();
                        let mut k = 0;
                        while done + k < n {
                            w.step(h)?;
                            k += 1;
                            if start.elapsed() >= SIGNAL_CHECK {
                                break;
                            }
                        }
                        Ok::<usize, SimError>(k)
                    })
                    .map_err(py_err)?;
                py.check_signals()?;
            }
            Ok(())
        }
        match &mut self.inner {
            Inner::D2(w) => run(py, w, h, n),
            Inner::D3(w) => run(py, w, h, n),
        }
    }

    /// Dimension of the world.
    #[getter]
    fn dim(&self) -> usize {
        match self.inner {
            Inner::D2(_) => 2,
            Inner::D3(_) => 3,
        }
    }

    /// Number of particles.
    fn __len__(&mut self) -> usize {
        with_world!(self, w, D => { let _ = D; w.len() })
    }

    /// Particle range `(first, count)` of body `b`.
    fn body_range(&mut self, b: usize) -> PyResult<(usize, usize)> {
        with_world!(self, w, D => {
            let _ = D;
            if b >= w.body_count() {
                return Err(PyValueError::new_err(format!("no body {b}")));
            }
            Ok(w.body_range(b))
        })
    }

    /// Positions `(n, d)` (a copy).
    fn positions<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        with_world!(self, w, D => to_array::<D>(py, w.positions()))
    }

    /// Velocities `(n, d)` (a copy).
    fn velocities<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        with_world!(self, w, D => to_array::<D>(py, w.velocities()))
    }

    /// Overwrite all positions with an `(n, d)` array of finite values.
    fn set_positions(&mut self, x: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        with_world!(self, w, D => w.set_positions(&rows::<D>(&x, "positions")?).map_err(py_err))
    }

    /// Overwrite all velocities with an `(n, d)` array of finite values.
    fn set_velocities(&mut self, v: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        with_world!(self, w, D => w.set_velocities(&rows::<D>(&v, "velocities")?).map_err(py_err))
    }

    /// Pin or release particles.
    fn set_pinned(&mut self, indices: Vec<usize>, pinned: bool) -> PyResult<()> {
        with_world!(self, w, D => {
            let _ = D;
            if let Some(&i) = indices.iter().find(|&&i| i >= w.len()) {
                return Err(PyValueError::new_err(format!("no particle {i}")));
            }
            indices.iter().for_each(|&i| w.set_pinned(i, pinned));
            Ok(())
        })
    }

    /// External force and drag coefficient on particles.
    fn set_force(&mut self, indices: Vec<usize>, force: Vec<f64>, drag: f64) -> PyResult<()> {
        with_world!(self, w, D => {
            let f = vector::<D>(force, "force")?;
            if let Some(&i) = indices.iter().find(|&&i| i >= w.len()) {
                return Err(PyValueError::new_err(format!("no particle {i}")));
            }
            indices.iter().try_for_each(|&i| w.set_force(i, f, drag)).map_err(py_err)
        })
    }

    /// Combined goal positions `(n, d)` of the current state.
    fn goal_positions<'py>(
        &mut self,
        py: Python<'py>,
        h: f64,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        with_world!(self, w, D => to_array::<D>(py, &w.goal_positions(h).map_err(py_err)?))
    }

    /// Plastic deformation `S_p` of every cluster, `(clusters, d, d)`.
    fn plastic_deformations<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        with_world!(self, w, D => {
            let s = w.plastic_deformations().map_err(py_err)?;
            let mut flat = with_capacity(s.len().saturating_mul(D * D)).map_err(py_err)?;
            flat.extend(s.iter().flat_map(|m| m.0.into_iter().flatten()));
            flat.into_pyarray(py).reshape(vec![s.len(), D, D])
        })
    }

    /// Energy (kinetic, potential), momenta and the largest speed, as a dict.
    fn metrics<'py>(&mut self, py: Python<'py>, h: f64) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        with_world!(self, w, D => {
            let _ = D;
            let m = w.metrics(h).map_err(py_err)?;
            d.set_item("kinetic", m.kinetic)?;
            d.set_item("potential", m.potential)?;
            d.set_item("linear_momentum", m.linear_momentum.to_vec())?;
            d.set_item("angular_momentum", m.angular_momentum.to_vec())?;
            d.set_item("max_speed", m.max_speed)?;
        });
        Ok(d)
    }
}

/// Overlapping grid clusters of an `(n, d)` point set (2×2(×2) blocks of cells).
#[pyfunction]
fn grid_clusters(positions: PyReadonlyArrayDyn<'_, f64>, cell: f64) -> PyResult<Vec<Vec<usize>>> {
    if cell.is_nan() || cell <= 0.0 {
        return Err(PyValueError::new_err(format!(
            "cell must be positive, got {cell}"
        )));
    }
    match positions.shape().get(1) {
        Some(2) => {
            sim::grid_clusters::<2>(&rows::<2>(&positions, "positions")?, cell).map_err(py_err)
        }
        Some(3) => {
            sim::grid_clusters::<3>(&rows::<3>(&positions, "positions")?, cell).map_err(py_err)
        }
        _ => Err(PyValueError::new_err(format!(
            "positions must be (n, 2) or (n, 3), got {:?}",
            positions.shape()
        ))),
    }
}
