//! The paper's numbers that our tables are set beside (transcribed from
//! `shared/docs/eigentrajectory-paper.tex`, Tables 2, 3, 5 and 6).

/// The ETH/UCY scenes, in the paper's column order.
pub const SCENES: [&str; 5] = ["eth", "hotel", "univ", "zara1", "zara2"];

/// The pixel datasets of Table 2, after the ETH/UCY AVG row.
pub const PIXEL_DATASETS: [&str; 2] = ["sdd", "gcs"];

/// How far our ADE and FDE may be from the paper's: the acceptance band of the reproduction,
/// ±0.02 m in ET space and ±0.05 m in Euclidean space on ETH/UCY, ±0.5 px in both on SDD and GCS.
pub fn tolerance(space: &str, dataset: &str) -> f64 {
    match (PIXEL_DATASETS.contains(&dataset), space) {
        (true, _) => 0.5,
        (false, "et") => 0.02,
        (false, _) => 0.05,
    }
}

/// One scene row of Table 2 for one backbone: Euclidean and ET `[ADE, FDE, TCC, COL]` and the
/// printed Gain (in %, as printed: computed from unrounded FDEs).
pub struct Table2Row {
    /// `eth` … `zara2`, `avg` (of those five), `sdd` or `gcs`.
    pub scene: &'static str,
    /// The original model.
    pub euclidean: [f64; 4],
    /// EigenTrajectory with this backbone.
    pub et: [f64; 4],
    /// Printed Gain.
    pub gain: f64,
}

const fn row(scene: &'static str, euclidean: [f64; 4], et: [f64; 4], gain: f64) -> Table2Row {
    Table2Row { scene, euclidean, et, gain }
}

/// Table 2 for each backbone it has: the five ETH/UCY scenes (metres), their AVG, then SDD and
/// GCS (pixels).
pub fn table2(backbone: &str) -> Option<&'static [Table2Row; 8]> {
    const STGCNN: [Table2Row; 8] = [
        row("eth", [0.650, 1.097, 0.510, 1.804], [0.365, 0.582, 0.471, 1.050], 46.9),
        row("hotel", [0.496, 0.858, 0.270, 3.936], [0.147, 0.220, 0.272, 1.700], 74.3),
        row("univ", [0.441, 0.798, 0.637, 9.691], [0.246, 0.427, 0.751, 8.548], 46.5),
        row("zara1", [0.341, 0.532, 0.710, 2.528], [0.217, 0.393, 0.808, 1.396], 26.1),
        row("zara2", [0.305, 0.482, 0.394, 7.150], [0.168, 0.290, 0.645, 6.212], 39.7),
        row("avg", [0.447, 0.753, 0.504, 5.022], [0.229, 0.383, 0.589, 3.781], 49.2),
        row("sdd", [20.76, 33.18, 0.471, 0.679], [8.11, 13.35, 0.578, 0.541], 59.8),
        row("gcs", [14.72, 23.87, 0.698, 3.921], [8.45, 14.49, 0.834, 3.354], 39.3),
    ];
    const SGCN: [Table2Row; 8] = [
        row("eth", [0.567, 0.997, 0.545, 1.686], [0.360, 0.565, 0.438, 1.160], 43.3),
        row("hotel", [0.308, 0.533, 0.295, 2.523], [0.131, 0.210, 0.269, 1.752], 60.7),
        row("univ", [0.374, 0.668, 0.689, 6.846], [0.244, 0.428, 0.791, 8.362], 35.9),
        row("zara1", [0.285, 0.508, 0.746, 0.791], [0.200, 0.347, 0.841, 1.147], 31.6),
        row("zara2", [0.225, 0.422, 0.491, 2.234], [0.153, 0.261, 0.611, 5.892], 38.1),
        row("avg", [0.352, 0.626, 0.553, 2.816], [0.218, 0.362, 0.590, 3.663], 42.1),
        row("sdd", [11.42, 18.96, 0.570, 4.450], [8.05, 13.25, 0.582, 0.541], 30.1),
        row("gcs", [11.18, 20.65, 0.777, 1.450], [7.86, 13.38, 0.849, 3.145], 35.2),
    ];
    const PECNET: [Table2Row; 8] = [
        row("eth", [0.610, 1.073, 0.596, 3.076], [0.365, 0.572, 0.580, 1.215], 46.7),
        row("hotel", [0.222, 0.390, 0.335, 5.689], [0.132, 0.211, 0.298, 1.192], 45.9),
        row("univ", [0.335, 0.558, 0.752, 3.804], [0.244, 0.432, 0.765, 8.310], 22.6),
        row("zara1", [0.250, 0.448, 0.808, 2.993], [0.195, 0.348, 0.828, 0.996], 22.4),
        row("zara2", [0.186, 0.332, 0.596, 4.910], [0.143, 0.250, 0.628, 2.817], 24.8),
        row("avg", [0.321, 0.560, 0.617, 4.094], [0.216, 0.362, 0.620, 2.906], 35.3),
        row("sdd", [9.97, 15.89, 0.647, 1.444], [8.12, 13.10, 0.575, 2.970], 17.6),
        row("gcs", [17.08, 29.30, 0.708, 2.866], [7.42, 12.49, 0.888, 2.970], 57.4),
    ];
    const AGENTFORMER: [Table2Row; 8] = [
        row("eth", [0.456, 0.797, 0.594, 1.105], [0.362, 0.568, 0.487, 1.105], 28.7),
        row("hotel", [0.142, 0.222, 0.363, 0.579], [0.147, 0.222, 0.267, 1.866], -0.1),
        row("univ", [0.254, 0.454, 0.775, 4.636], [0.244, 0.430, 0.747, 8.416], 5.4),
        row("zara1", [0.176, 0.303, 0.839, 0.235], [0.216, 0.397, 0.808, 1.416], -31.1),
        row("zara2", [0.141, 0.237, 0.565, 1.186], [0.166, 0.290, 0.731, 6.010], -22.1),
        row("avg", [0.234, 0.403, 0.627, 1.548], [0.227, 0.381, 0.608, 3.763], 5.3),
        row("sdd", [8.68, 14.92, 0.608, 0.379], [8.10, 13.43, 0.590, 0.562], 10.0),
        row("gcs", [10.18, 16.91, 0.840, 2.319], [8.41, 14.56, 0.889, 3.263], 13.9),
    ];
    match backbone {
        "stgcnn" => Some(&STGCNN),
        "sgcn" => Some(&SGCN),
        "pecnet" => Some(&PECNET),
        "agentformer" => Some(&AGENTFORMER),
        _ => None,
    }
}

/// One row of Table 3: a method's ADE/FDE on the five scenes and AVG.
pub struct Table3Row {
    /// As printed (with † where the paper marks fixed GitHub issues).
    pub method: &'static str,
    /// `(ADE, FDE)` for eth, hotel, univ, zara1, zara2, avg.
    pub values: [(f64, f64); 6],
}

const fn t3(method: &'static str, values: [(f64, f64); 6]) -> Table3Row {
    Table3Row { method, values }
}

/// Table 3's other methods, quoted from the paper (never ours).
pub const TABLE3_QUOTED: [Table3Row; 17] = [
    t3("Social-LSTM", [(1.09, 2.35), (0.79, 1.76), (0.67, 1.40), (0.47, 1.00), (0.56, 1.17), (0.72, 1.54)]),
    t3("Social-GAN", [(0.87, 1.62), (0.67, 1.37), (0.76, 1.52), (0.35, 0.68), (0.42, 0.84), (0.61, 1.21)]),
    t3("STGAT", [(0.65, 1.12), (0.35, 0.66), (0.52, 1.10), (0.34, 0.69), (0.29, 0.60), (0.43, 0.83)]),
    t3("Social-STGCNN", [(0.64, 1.11), (0.49, 0.85), (0.44, 0.79), (0.34, 0.53), (0.30, 0.48), (0.44, 0.75)]),
    t3("PECNet†", [(0.61, 1.07), (0.22, 0.39), (0.34, 0.56), (0.25, 0.45), (0.19, 0.33), (0.32, 0.56)]),
    t3("Trajectron++†", [(0.61, 1.03), (0.20, 0.28), (0.30, 0.55), (0.24, 0.41), (0.18, 0.32), (0.31, 0.52)]),
    t3("SGCN", [(0.57, 1.00), (0.31, 0.53), (0.37, 0.67), (0.29, 0.51), (0.22, 0.42), (0.35, 0.63)]),
    t3("LB-EBM†", [(0.60, 1.06), (0.21, 0.38), (0.28, 0.54), (0.21, 0.39), (0.15, 0.30), (0.29, 0.53)]),
    t3("AgentFormer†", [(0.46, 0.80), (0.14, 0.22), (0.25, 0.45), (0.18, 0.30), (0.14, 0.24), (0.23, 0.40)]),
    t3("ExpertTraj", [(0.37, 0.65), (0.11, 0.15), (0.20, 0.44), (0.15, 0.31), (0.12, 0.26), (0.19, 0.36)]),
    t3("MemoNet", [(0.40, 0.61), (0.11, 0.17), (0.24, 0.43), (0.18, 0.32), (0.14, 0.24), (0.21, 0.35)]),
    t3("Social-Implicit", [(0.66, 1.44), (0.20, 0.36), (0.31, 0.60), (0.25, 0.50), (0.22, 0.43), (0.33, 0.67)]),
    t3("MID", [(0.39, 0.66), (0.13, 0.22), (0.22, 0.45), (0.17, 0.30), (0.13, 0.27), (0.21, 0.38)]),
    t3("NCE-STGCNN", [(0.67, 1.22), (0.44, 0.68), (0.47, 0.88), (0.33, 0.52), (0.29, 0.48), (0.44, 0.76)]),
    t3("Causal-STGCNN", [(0.64, 1.00), (0.38, 0.45), (0.49, 0.81), (0.34, 0.53), (0.32, 0.49), (0.43, 0.66)]),
    t3("GP-Graph-STGCNN", [(0.48, 0.77), (0.24, 0.40), (0.29, 0.47), (0.24, 0.40), (0.23, 0.40), (0.29, 0.49)]),
    t3("NPSN-STGCNN", [(0.44, 0.65), (0.21, 0.34), (0.28, 0.44), (0.25, 0.43), (0.22, 0.38), (0.28, 0.45)]),
];

/// Table 3's EigenTrajectory rows, by backbone, in the paper's order.
pub const TABLE3_ET: [(&str, Table3Row); 6] = [
    ("stgcnn", t3("ET-STGCNN", [(0.36, 0.58), (0.15, 0.22), (0.25, 0.43), (0.22, 0.39), (0.17, 0.29), (0.23, 0.38)])),
    (
        "agentformer",
        t3("ET-AgentFormer", [(0.36, 0.57), (0.15, 0.22), (0.24, 0.43), (0.22, 0.40), (0.17, 0.29), (0.23, 0.38)]),
    ),
    (
        "implicit",
        t3("ET-Implicit", [(0.36, 0.57), (0.13, 0.21), (0.24, 0.43), (0.21, 0.37), (0.15, 0.26), (0.22, 0.37)]),
    ),
    ("sgcn", t3("ET-SGCN", [(0.36, 0.57), (0.13, 0.21), (0.24, 0.43), (0.20, 0.35), (0.15, 0.26), (0.22, 0.36)])),
    ("pecnet", t3("ET-PECNet", [(0.36, 0.57), (0.13, 0.21), (0.24, 0.43), (0.19, 0.35), (0.14, 0.25), (0.22, 0.36)])),
    ("lbebm", t3("ET-LB-EBM", [(0.36, 0.53), (0.12, 0.19), (0.24, 0.43), (0.19, 0.33), (0.14, 0.24), (0.21, 0.34)])),
];

/// One row of the paper's Tables 5 and 6 (SGCN): `(ADE, FDE)` for eth, hotel, univ, zara1,
/// zara2, avg, as printed.
pub struct AblationRow {
    /// `euclidean` or `et`.
    pub space: &'static str,
    /// Table 5: `All`, `NL` or `Diff`; Table 6: `-` (no noise), the σ as printed, or `Diff`.
    pub label: &'static str,
    /// The values.
    pub values: [(f64, f64); 6],
}

const fn ab(space: &'static str, label: &'static str, values: [(f64, f64); 6]) -> AblationRow {
    AblationRow { space, label, values }
}

/// The paper's Table 5 (SGCN): all pedestrians, the non-linear ones, and the printed Diff
/// (All − NL).
pub const TABLE5: [AblationRow; 6] = [
    ab("euclidean", "All", [(0.57, 1.00), (0.31, 0.53), (0.37, 0.67), (0.29, 0.51), (0.23, 0.42), (0.35, 0.63)]),
    ab("euclidean", "NL", [(0.65, 1.16), (0.46, 0.82), (0.49, 0.92), (0.39, 0.78), (0.50, 1.03), (0.50, 0.94)]),
    ab(
        "euclidean",
        "Diff",
        [(-0.08, -0.17), (-0.15, -0.29), (-0.12, -0.25), (-0.11, -0.28), (-0.27, -0.61), (-0.15, -0.32)],
    ),
    ab("et", "All", [(0.36, 0.57), (0.13, 0.21), (0.24, 0.43), (0.20, 0.35), (0.15, 0.26), (0.22, 0.36)]),
    ab("et", "NL", [(0.41, 0.65), (0.19, 0.31), (0.32, 0.55), (0.25, 0.43), (0.32, 0.53), (0.30, 0.49)]),
    ab("et", "Diff", [(-0.05, -0.08), (-0.06, -0.10), (-0.08, -0.12), (-0.05, -0.08), (-0.17, -0.27), (-0.08, -0.13)]),
];

/// The paper's Table 6 (SGCN): no noise (`-`), Gaussian noise of σ = 0.02, 0.05, 0.10 m on the
/// observation, and the printed Diff (no noise − σ 0.10).
pub const TABLE6: [AblationRow; 10] = [
    ab("euclidean", "-", [(0.57, 1.00), (0.31, 0.53), (0.37, 0.67), (0.29, 0.51), (0.23, 0.42), (0.35, 0.63)]),
    ab("euclidean", "0.02", [(0.58, 1.01), (0.35, 0.59), (0.39, 0.69), (0.30, 0.54), (0.27, 0.48), (0.38, 0.66)]),
    ab("euclidean", "0.05", [(0.63, 1.09), (0.42, 0.69), (0.45, 0.79), (0.37, 0.65), (0.35, 0.61), (0.44, 0.77)]),
    ab("euclidean", "0.10", [(0.75, 1.28), (0.60, 1.00), (0.61, 1.05), (0.56, 0.98), (0.53, 0.89), (0.61, 1.04)]),
    ab(
        "euclidean",
        "Diff",
        [(-0.18, -0.29), (-0.29, -0.46), (-0.24, -0.38), (-0.27, -0.47), (-0.31, -0.47), (-0.26, -0.42)],
    ),
    ab("et", "-", [(0.36, 0.57), (0.13, 0.21), (0.24, 0.43), (0.20, 0.35), (0.15, 0.26), (0.22, 0.36)]),
    ab("et", "0.02", [(0.37, 0.58), (0.14, 0.22), (0.25, 0.44), (0.21, 0.37), (0.17, 0.28), (0.23, 0.38)]),
    ab("et", "0.05", [(0.41, 0.62), (0.17, 0.25), (0.29, 0.48), (0.26, 0.42), (0.20, 0.32), (0.26, 0.41)]),
    ab("et", "0.10", [(0.47, 0.68), (0.25, 0.33), (0.36, 0.55), (0.36, 0.53), (0.27, 0.39), (0.34, 0.50)]),
    ab("et", "Diff", [(-0.11, -0.11), (-0.11, -0.12), (-0.11, -0.12), (-0.16, -0.18), (-0.12, -0.13), (-0.12, -0.13)]),
];

/// The paper's Table 4 (SGCN, ADE/FDE): the baseline, each step into ET space, and the anchors
/// alone clustered in either space. `space` holds the section (`model` or `anchors`).
pub const TABLE4: [AblationRow; 6] = [
    ab("model", "Baseline", [(0.57, 1.00), (0.31, 0.53), (0.37, 0.67), (0.29, 0.51), (0.23, 0.42), (0.35, 0.63)]),
    ab(
        "model",
        "+ Observed trajectory",
        [(0.50, 0.79), (0.21, 0.34), (0.33, 0.62), (0.27, 0.48), (0.26, 0.44), (0.31, 0.53)],
    ),
    ab(
        "model",
        "+ Predicted trajectory",
        [(0.48, 0.70), (0.17, 0.27), (0.33, 0.61), (0.26, 0.47), (0.22, 0.40), (0.29, 0.49)],
    ),
    ab(
        "model",
        "+ Trajectory anchor",
        [(0.36, 0.57), (0.13, 0.21), (0.24, 0.43), (0.20, 0.35), (0.15, 0.26), (0.22, 0.36)],
    ),
    ab(
        "anchors",
        "Euclidean anchor",
        [(0.47, 0.76), (0.18, 0.30), (0.36, 0.69), (0.35, 0.67), (0.25, 0.48), (0.32, 0.58)],
    ),
    ab("anchors", "ET anchor", [(0.36, 0.57), (0.14, 0.23), (0.24, 0.43), (0.22, 0.40), (0.17, 0.29), (0.23, 0.38)]),
];
