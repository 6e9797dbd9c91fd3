//! Control-authority geometry: the attainable set Ω = {H f : 0 ≤ f ≤ η K} (a zonotope),
//! the ACAI ρ(d, ∂Ω) (seed eq. 7), the degree of controllability σ (eq. 9–10) and the
//! input-dependent safety measure s (eq. 14).

pub use hil_harness::wire::Model;
use hil_harness::{Airframe, MAX_ROTORS};
use nalgebra::{SMatrix, SVector, Vector4};

use crate::linalg::symmetric_eigen;

/// Most (n−1)-subsets of 8 columns: C(8, 3) for n = 4.
pub const MAX_FACETS: usize = 56;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AuthorityError {
    #[error("rotor count {0} outside 1..={MAX_ROTORS}")]
    RotorCount(usize),
    #[error("rotor {rotor}: efficiency {eta} outside [0, 1]")]
    Efficiency { rotor: usize, eta: f64 },
    #[error("rotor {rotor}: maximum thrust {k} is not finite and ≥ 0")]
    MaxThrust { rotor: usize, k: f64 },
    #[error("rotor {rotor}: effectiveness column is not finite")]
    Effectiveness { rotor: usize },
}

/// Ω for one model, with its facets precomputed. Built once per (airframe, model, η);
/// every query after that is allocation-free.
#[derive(Debug, Clone)]
pub struct AttainableSet<const N: usize> {
    /// Generators g_j = h_j η_j K_j: Ω = {Σ t_j g_j : t ∈ [0, 1]^m}.
    generators: [SVector<f64, N>; MAX_ROTORS],
    m: usize,
    /// u_c = H η K / 2.
    center: SVector<f64, N>,
    /// Unit facet normals ξ and half-widths Σ_j |ξᵀ g_j| / 2.
    normals: [SVector<f64, N>; MAX_FACETS],
    half_widths: [f64; MAX_FACETS],
    n_facets: usize,
    /// Orthonormal basis of span(H)^⊥ when Ω is flat (rank < N); then ρ ≤ 0 everywhere.
    complement: [SVector<f64, N>; N],
    n_complement: usize,
    rho_max: f64,
    /// Rounding scale of ρ: values within it of 0 are on the boundary.
    rho_tol: f64,
}

/// Calls `f` with every k-subset of 0..m (k ≤ 3) in lexicographic order.
fn for_each_combination(m: usize, k: usize, mut f: impl FnMut(&[usize])) {
    if k > m {
        return;
    }
    let mut idx = [0, 1, 2];
    loop {
        f(&idx[..k]);
        let mut p = k;
        loop {
            if p == 0 {
                return;
            }
            p -= 1;
            if idx[p] < m - k + p {
                idx[p] += 1;
                for q in p + 1..k {
                    idx[q] = idx[q - 1] + 1;
                }
                break;
            }
        }
    }
}

/// Determinant of the k×k leading block of `a` (k ≤ 3).
fn det_small(a: &[[f64; 3]; 3], k: usize) -> f64 {
    match k {
        0 => 1.0,
        1 => a[0][0],
        2 => a[0][0] * a[1][1] - a[0][1] * a[1][0],
        _ => {
            a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
                + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
        }
    }
}

/// Vector orthogonal to the N−1 given vectors (generalised cross product by cofactors).
/// Its norm is the (N−1)-volume they span, so zero means rank < N−1.
fn cofactor_normal<const N: usize>(cols: &[SVector<f64, N>]) -> SVector<f64, N> {
    let k = N - 1;
    let mut xi = SVector::<f64, N>::zeros();
    for skip in 0..N {
        let mut minor = [[0.0; 3]; 3];
        for (r, c) in cols.iter().take(k).enumerate() {
            let mut cc = 0;
            for j in 0..N {
                if j != skip {
                    minor[r][cc] = c[j];
                    cc += 1;
                }
            }
        }
        let sign = if skip % 2 == 0 { 1.0 } else { -1.0 };
        xi[skip] = sign * det_small(&minor, k);
    }
    xi
}

impl<const N: usize> AttainableSet<N> {
    /// `h`: the model's rows of B_f (columns beyond `m` ignored); `max_thrust`: K_i;
    /// `efficiency`: η_i ∈ [0, 1] (1 healthy, 0 failed).
    pub fn new(
        h: &SMatrix<f64, N, MAX_ROTORS>,
        max_thrust: &[f64; MAX_ROTORS],
        efficiency: &[f64; MAX_ROTORS],
        m: usize,
    ) -> Result<Self, AuthorityError> {
        assert!((2..=4).contains(&N), "models have 2 to 4 axes");
        if m == 0 || m > MAX_ROTORS {
            return Err(AuthorityError::RotorCount(m));
        }
        let mut generators = [SVector::<f64, N>::zeros(); MAX_ROTORS];
        for j in 0..m {
            let (eta, k) = (efficiency[j], max_thrust[j]);
            if !(0.0..=1.0).contains(&eta) {
                return Err(AuthorityError::Efficiency { rotor: j + 1, eta });
            }
            if !(k.is_finite() && k >= 0.0) {
                return Err(AuthorityError::MaxThrust { rotor: j + 1, k });
            }
            let col: SVector<f64, N> = h.column(j).into_owned();
            if !col.iter().all(|v| v.is_finite()) {
                return Err(AuthorityError::Effectiveness { rotor: j + 1 });
            }
            generators[j] = col * (eta * k);
        }
        let center = generators[..m].iter().sum::<SVector<f64, N>>() * 0.5;
        let scale = generators[..m].iter().map(|g| g.norm()).fold(0.0, f64::max);

        let mut set = AttainableSet {
            generators,
            m,
            center,
            normals: [SVector::zeros(); MAX_FACETS],
            half_widths: [0.0; MAX_FACETS],
            n_facets: 0,
            complement: [SVector::zeros(); N],
            n_complement: 0,
            rho_max: 0.0,
            rho_tol: 1e-12 * generators[..m].iter().map(|g| g.norm()).sum::<f64>(),
        };

        // Flat Ω (zero volume): find span(H)^⊥ from the eigenvectors of G Gᵀ.
        let mut ggt = SMatrix::<f64, N, N>::zeros();
        for g in &generators[..m] {
            ggt += g * g.transpose();
        }
        let (eigenvalues, eigenvectors) = symmetric_eigen(&ggt);
        let tol = 1e-12 * scale * scale * (m as f64) + f64::MIN_POSITIVE;
        for i in 0..N {
            if eigenvalues[i] <= tol {
                set.complement[set.n_complement] = eigenvectors.column(i).into_owned();
                set.n_complement += 1;
            }
        }
        if set.n_complement > 0 {
            return Ok(set);
        }

        // Full-dimensional: one facet pair per (N−1)-subset of generators of rank N−1.
        for_each_combination(m, N - 1, |idx| {
            let mut cols = [SVector::<f64, N>::zeros(); 3];
            for (c, &i) in cols.iter_mut().zip(idx) {
                let n = generators[i].norm();
                *c = if n > 0.0 { generators[i] / n } else { SVector::zeros() };
            }
            let xi = cofactor_normal(&cols[..N - 1]);
            let norm = xi.norm();
            // Unit columns: a tiny volume means the subset is (nearly) rank-deficient.
            if norm <= 1e-9 {
                return;
            }
            let xi = xi / norm;
            if set.normals[..set.n_facets].iter().any(|n| (n.dot(&xi).abs() - 1.0).abs() < 1e-12) {
                return;
            }
            set.half_widths[set.n_facets] = generators[..m].iter().map(|g| xi.dot(g).abs()).sum::<f64>() * 0.5;
            set.normals[set.n_facets] = xi;
            set.n_facets += 1;
        });
        set.rho_max = set.half_widths[..set.n_facets].iter().copied().fold(f64::INFINITY, f64::min);
        Ok(set)
    }

    /// Number of distinct facet pairs.
    pub fn n_facets(&self) -> usize {
        self.n_facets
    }

    /// Ω has zero volume (some axis cannot be produced): ρ ≤ 0 everywhere, ρ_max = 0.
    pub fn is_flat(&self) -> bool {
        self.n_complement > 0
    }

    pub fn center(&self) -> SVector<f64, N> {
        self.center
    }

    /// ρ(d, ∂Ω), eq. 7: distance to the boundary, positive inside Ω, negative outside.
    /// Outside, only the sign and a lower bound on the distance are exact; see
    /// [`exterior_distance`](Self::exterior_distance). Non-finite d gives NaN.
    pub fn acai(&self, d: &SVector<f64, N>) -> f64 {
        if !d.iter().all(|v| v.is_finite()) {
            return f64::NAN;
        }
        let x = d - self.center;
        if self.n_complement > 0 {
            let off: f64 = self.complement[..self.n_complement].iter().map(|q| q.dot(&x).powi(2)).sum();
            let off = off.sqrt();
            return if off <= self.rho_tol { 0.0 } else { -off };
        }
        let mut rho = f64::INFINITY;
        for (xi, hw) in self.normals[..self.n_facets].iter().zip(&self.half_widths) {
            rho = rho.min(hw - xi.dot(&x).abs());
        }
        // A point on a facet (e.g. hover after a PNPNPN rotor loss) must read exactly 0,
        // not ±1e-16: Theorem 1 turns on the sign.
        if rho.abs() <= self.rho_tol { 0.0 } else { rho }
    }

    /// Ω's reach along its first axis (thrust, M1 and M2), precomputed from its facets for
    /// [`ThrustReach::max_thrust_at`]. Allocates: build it once, query it each cycle.
    pub fn thrust_reach(&self) -> ThrustReach<N> {
        let mut r = ThrustReach {
            g: Vec::new(),
            lo_hi: Vec::new(),
            torque_only: Vec::new(),
            center: self.center,
            flat: self.n_complement > 0,
            tol: self.rho_tol,
        };
        for (xi, hw) in self.normals[..self.n_facets].iter().zip(&self.half_widths) {
            if xi[0].abs() <= 1e-12 {
                r.torque_only.push((*xi, *hw));
                continue;
            }
            // |ξ·(u − c)| ≤ hw reads u₀ ∈ c₀ + g·c ∓ hw/|ξ₀| − g·d, with g = ξ/ξ₀, g₀ = 0.
            let mut g = xi / xi[0];
            g[0] = 0.0;
            let (mid, half) = (self.center[0] + g.dot(&self.center), hw / xi[0].abs());
            r.g.push(g);
            r.lo_hi.push((mid - half, mid + half));
        }
        r
    }

    /// ρ(u_c, ∂Ω), the largest ACAI (Lemma 1).
    pub fn rho_max(&self) -> f64 {
        self.rho_max
    }

    /// σ = ρ(d)/ρ(u_c), 0 when ρ ≤ 0 (eq. 9–10). NaN in, NaN out.
    pub fn degree_of_controllability(&self, d: &SVector<f64, N>) -> f64 {
        doc_from_rho(self.acai(d), self.rho_max)
    }

    /// Exact Euclidean distance from d to Ω: min ‖H f − d‖ over the thrust box, solved
    /// with clarabel. Zero inside Ω. Allocates: not for the per-cycle path.
    pub fn exterior_distance(&self, d: &SVector<f64, N>) -> Result<f64, ExteriorError> {
        use clarabel::algebra::CscMatrix;
        use clarabel::solver::{
            DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
        };
        if !d.iter().all(|v| v.is_finite()) {
            return Err(ExteriorError::NonFinite);
        }
        // Variables x = [t (m), r (N)]: t ∈ [0,1]^m scales the generators, r = G t − d.
        // min ‖r‖²  s.t.  G t − r = d,  −t ≤ 0,  t ≤ 1.
        let (m, nv) = (self.m, self.m + N);
        let mut p = vec![vec![0.0; nv]; nv];
        for i in 0..N {
            p[m + i][m + i] = 2.0;
        }
        let mut a = vec![vec![0.0; nv]; N + 2 * m];
        let mut b = vec![0.0; N + 2 * m];
        for i in 0..N {
            for j in 0..m {
                a[i][j] = self.generators[j][i];
            }
            a[i][m + i] = -1.0;
            b[i] = d[i];
        }
        for j in 0..m {
            a[N + j][j] = -1.0;
            a[N + m + j][j] = 1.0;
            b[N + m + j] = 1.0;
        }
        let cones = [ZeroConeT(N), NonnegativeConeT(2 * m)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(1e-12)
            .tol_gap_rel(1e-12)
            .tol_feas(1e-12)
            .build()
            .map_err(|e| ExteriorError::Solver(e.to_string()))?;
        let mut solver =
            DefaultSolver::new(&CscMatrix::from(&p), &vec![0.0; nv], &CscMatrix::from(&a), &b, &cones, settings)
                .map_err(|e| ExteriorError::Solver(e.to_string()))?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            s => return Err(ExteriorError::Solver(format!("{s:?}"))),
        }
        // Recompute the residual from a feasible t: robust to solver tolerance on r.
        let x = &solver.solution.x;
        let mut u = SVector::<f64, N>::zeros();
        for j in 0..m {
            u += self.generators[j] * x[j].clamp(0.0, 1.0);
        }
        Ok((u - d).norm())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExteriorError {
    #[error("disturbance has a non-finite component")]
    NonFinite,
    #[error("clarabel did not solve the distance QP: {0}")]
    Solver(String),
}

/// Each facet pair of Ω bounds the thrust to an interval at given torques; the pairs with no
/// thrust component bound the torques alone ([`AttainableSet::thrust_reach`]).
#[derive(Debug, Clone)]
pub struct ThrustReach<const N: usize> {
    g: Vec<SVector<f64, N>>,
    lo_hi: Vec<(f64, f64)>,
    torque_only: Vec<(SVector<f64, N>, f64)>,
    center: SVector<f64, N>,
    flat: bool,
    tol: f64,
}

impl<const N: usize> ThrustReach<N> {
    /// The largest first component (the thrust of M1 and M2) of a point of Ω whose other
    /// components are d's: how much thrust is left at the torques d asks for. `None` when no
    /// thrust reaches those torques, or Ω is flat. Allocation-free.
    pub fn max_thrust_at(&self, d: &SVector<f64, N>) -> Option<f64> {
        if self.flat || !d.iter().all(|v| v.is_finite()) {
            return None;
        }
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (g, (l, h)) in self.g.iter().zip(&self.lo_hi) {
            let t = g.dot(d);
            lo = lo.max(l - t);
            hi = hi.min(h - t);
        }
        let x = d - self.center;
        let torques_reached =
            self.torque_only.iter().all(|(xi, hw)| (xi.dot(&x) - xi[0] * x[0]).abs() <= hw + self.tol);
        (hi >= lo - self.tol && hi.is_finite() && torques_reached).then_some(hi)
    }
}

/// σ from ρ and ρ_max (eq. 9–10). Lemma 1 bounds σ by 1; the `min` only absorbs rounding.
pub fn doc_from_rho(rho: f64, rho_max: f64) -> f64 {
    if rho.is_nan() {
        f64::NAN
    } else if rho <= 0.0 || rho_max <= 0.0 {
        0.0
    } else {
        (rho / rho_max).min(1.0)
    }
}

/// s = (σ − σ_th)/(1 − σ_th), eq. 14. Safe when s ≥ 0.
pub fn safety_measure(sigma: f64, sigma_th: f64) -> f64 {
    (sigma - sigma_th) / (1.0 - sigma_th)
}

/// Conservative ACAI from an estimate: ρ(d̂) − k √λmax(P). Valid because ρ is 1-Lipschitz in d.
pub fn acai_lower_bound<const N: usize>(rho: f64, p_dd: &SMatrix<f64, N, N>, k: f64) -> f64 {
    let lambda = max_eigenvalue(p_dd);
    // f64::max would turn a NaN covariance into 0, i.e. full confidence.
    if lambda.is_nan() { f64::NAN } else { rho - k * lambda.max(0.0).sqrt() }
}

/// Largest eigenvalue of a symmetric matrix (NaN if it has a non-finite entry).
pub fn max_eigenvalue<const N: usize>(p: &SMatrix<f64, N, N>) -> f64 {
    if !p.iter().all(|v| v.is_finite()) {
        return f64::NAN;
    }
    symmetric_eigen(p).0.max()
}

/// Rows `rows` of a 4-row matrix.
pub fn select_rows<const N: usize>(b: &SMatrix<f64, 4, MAX_ROTORS>, rows: &[usize]) -> SMatrix<f64, N, MAX_ROTORS> {
    SMatrix::from_fn(|i, j| b[(rows[i], j)])
}

/// Entries `rows` of a 4-vector.
pub fn select_entries<const N: usize>(d: &Vector4<f64>, rows: &[usize]) -> SVector<f64, N> {
    SVector::from_fn(|i, _| d[rows[i]])
}

/// The authority picture of one model at one disturbance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelAuthority {
    pub rho: f64,
    pub rho_max: f64,
    pub sigma: f64,
    pub s: f64,
}

/// Ω for M1, M2 and M3 of one airframe at one efficiency vector.
#[derive(Debug, Clone)]
pub struct Authority {
    pub m1: AttainableSet<4>,
    pub m2: AttainableSet<3>,
    pub m3: AttainableSet<2>,
}

impl Authority {
    pub fn new(airframe: &Airframe, efficiency: &[f64; MAX_ROTORS]) -> Result<Self, AuthorityError> {
        let b = airframe.effectiveness();
        let k = airframe.max_thrust();
        Self::from_matrix(&b, &k, efficiency, airframe.n_rotors())
    }

    pub fn from_matrix(
        b: &SMatrix<f64, 4, MAX_ROTORS>,
        max_thrust: &[f64; MAX_ROTORS],
        efficiency: &[f64; MAX_ROTORS],
        m: usize,
    ) -> Result<Self, AuthorityError> {
        Ok(Authority {
            m1: AttainableSet::new(&select_rows(b, Model::M1.rows()), max_thrust, efficiency, m)?,
            m2: AttainableSet::new(&select_rows(b, Model::M2.rows()), max_thrust, efficiency, m)?,
            m3: AttainableSet::new(&select_rows(b, Model::M3.rows()), max_thrust, efficiency, m)?,
        })
    }

    /// ρ, ρ_max, σ and s of one model, from the full 4-DoF disturbance d.
    pub fn evaluate(&self, model: Model, d: &Vector4<f64>, sigma_th: f64) -> ModelAuthority {
        let (rho, rho_max) = match model {
            Model::M1 => (self.m1.acai(d), self.m1.rho_max()),
            Model::M2 => (self.m2.acai(&select_entries(d, Model::M2.rows())), self.m2.rho_max()),
            Model::M3 => (self.m3.acai(&select_entries(d, Model::M3.rows())), self.m3.rho_max()),
        };
        let sigma = doc_from_rho(rho, rho_max);
        ModelAuthority { rho, rho_max, sigma, s: safety_measure(sigma, sigma_th) }
    }

    /// All three models at once.
    pub fn evaluate_all(&self, d: &Vector4<f64>, sigma_th: &[f64; 3]) -> [ModelAuthority; 3] {
        Model::ALL.map(|m| self.evaluate(m, d, sigma_th[m.index()]))
    }

    /// Exact distance from d to the model's Ω (0 inside).
    pub fn exterior_distance(&self, model: Model, d: &Vector4<f64>) -> Result<f64, ExteriorError> {
        match model {
            Model::M1 => self.m1.exterior_distance(d),
            Model::M2 => self.m2.exterior_distance(&select_entries(d, Model::M2.rows())),
            Model::M3 => self.m3.exterior_distance(&select_entries(d, Model::M3.rows())),
        }
    }
}

/// The largest payload (kg) at `offset_m` from the CoG (body frame) for which hover keeps
/// σ1 ≥ σ_th: the payload adds weight Δm g and the torque of that weight about the CoG,
/// d = [(m + Δm) g, −r_y Δm g, r_x Δm g, 0]. Bisection to 0.1 g; None if even hover
/// without payload is below the threshold.
pub fn max_payload_kg(airframe: &Airframe, offset_m: [f64; 3], sigma_th: f64) -> Result<Option<f64>, AuthorityError> {
    let auth = Authority::new(airframe, &[1.0; MAX_ROTORS])?;
    let g = airframe.gravity_mps2;
    let sigma = |dm: f64| {
        let d = Vector4::new((airframe.mass_kg + dm) * g, -offset_m[1] * dm * g, offset_m[0] * dm * g, 0.0);
        auth.m1.degree_of_controllability(&d)
    };
    if sigma(0.0) < sigma_th {
        return Ok(None);
    }
    let (mut lo, mut hi) = (0.0, airframe.mass_kg);
    while sigma(hi) >= sigma_th {
        hi *= 2.0;
        if hi > 1e6 {
            return Ok(Some(f64::INFINITY));
        }
    }
    while hi - lo > 1e-4 {
        let mid = 0.5 * (lo + hi);
        if sigma(mid) >= sigma_th { lo = mid } else { hi = mid }
    }
    Ok(Some(lo))
}
