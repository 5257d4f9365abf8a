//! Particle snapshots as VTK XML unstructured grids (`.vtu`) and a `.pvd`
//! series that ParaView opens as one time-dependent data set.

use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

use mpflow_solver::Snapshot;

/// Writes snapshots into a folder and remembers them for the series file.
pub struct VtkSeries {
    dir: PathBuf,
    written: Vec<(f64, String)>,
}

impl VtkSeries {
    /// A writer into `dir` (created if missing).
    pub fn new(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        Ok(VtkSeries { dir: dir.to_path_buf(), written: Vec::new() })
    }

    /// Writes one snapshot as `particles_NNNN.vtu`.
    pub fn write(&mut self, s: &Snapshot) -> std::io::Result<PathBuf> {
        let name = format!("particles_{:04}.vtu", s.index);
        let path = self.dir.join(&name);
        std::fs::write(&path, vtu(s))?;
        self.written.push((s.time, name));
        Ok(path)
    }

    /// Writes `particles.pvd` listing every snapshot written so far.
    pub fn finish(&self) -> std::io::Result<PathBuf> {
        let path = self.dir.join("particles.pvd");
        let mut f = std::fs::File::create(&path)?;
        writeln!(f, r#"<?xml version="1.0"?>"#)?;
        writeln!(f, r#"<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">"#)?;
        writeln!(f, "  <Collection>")?;
        for (t, name) in &self.written {
            writeln!(f, r#"    <DataSet timestep="{t}" group="" part="0" file="{name}"/>"#)?;
        }
        writeln!(f, "  </Collection>\n</VTKFile>")?;
        Ok(path)
    }
}

/// The VTU text of a snapshot: one vertex cell per point, with pressure,
/// density and velocity as point data.
fn vtu(s: &Snapshot) -> String {
    let n = s.positions.len();
    let mut out = String::with_capacity(n * 120 + 1024);
    out.push_str(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"UnstructuredGrid\" version=\"0.1\" byte_order=\"LittleEndian\">\n",
    );
    let _ = writeln!(out, "<UnstructuredGrid>\n<Piece NumberOfPoints=\"{n}\" NumberOfCells=\"{n}\">");
    out.push_str("<PointData Scalars=\"pressure\" Vectors=\"velocity\">\n");
    scalars(&mut out, "pressure", &s.pressure);
    scalars(&mut out, "density", &s.density);
    vectors(&mut out, "velocity", &s.velocities);
    out.push_str("</PointData>\n<Points>\n");
    vectors(&mut out, "points", &s.positions);
    out.push_str("</Points>\n<Cells>\n<DataArray type=\"Int64\" Name=\"connectivity\" format=\"ascii\">\n");
    for i in 0..n {
        let _ = write!(out, "{i} ");
    }
    out.push_str("\n</DataArray>\n<DataArray type=\"Int64\" Name=\"offsets\" format=\"ascii\">\n");
    for i in 0..n {
        let _ = write!(out, "{} ", i + 1);
    }
    out.push_str("\n</DataArray>\n<DataArray type=\"UInt8\" Name=\"types\" format=\"ascii\">\n");
    for _ in 0..n {
        out.push_str("1 ");
    }
    out.push_str("\n</DataArray>\n</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n");
    out
}

fn scalars(out: &mut String, name: &str, v: &[f64]) {
    let _ = writeln!(out, "<DataArray type=\"Float64\" Name=\"{name}\" format=\"ascii\">");
    for x in v {
        let _ = write!(out, "{x:e} ");
    }
    out.push_str("\n</DataArray>\n");
}

fn vectors(out: &mut String, name: &str, v: &[[f64; 3]]) {
    let _ = writeln!(out, "<DataArray type=\"Float64\" Name=\"{name}\" NumberOfComponents=\"3\" format=\"ascii\">");
    for x in v {
        let _ = write!(out, "{:e} {:e} {:e} ", x[0], x[1], x[2]);
    }
    out.push_str("\n</DataArray>\n");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_vtu_and_pvd() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = VtkSeries::new(dir.path()).unwrap();
        let snap = Snapshot {
            index: 0,
            time: 0.5,
            positions: vec![[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
            velocities: vec![[0.0; 3]; 2],
            pressure: vec![1.0, 2.0],
            density: vec![1000.0, 1000.0],
        };
        let p = w.write(&snap).unwrap();
        let text = std::fs::read_to_string(p).unwrap();
        assert!(text.contains("NumberOfPoints=\"2\""));
        assert!(text.contains("Name=\"pressure\""));
        let pvd = std::fs::read_to_string(w.finish().unwrap()).unwrap();
        assert!(pvd.contains("timestep=\"0.5\"") && pvd.contains("particles_0000.vtu"));
    }
}
