use spikedrive_plot::*;
fn main() {
    let f = Figure { title: "abcdefghijklmnopqrstuvwxyz rejected jjj".into(), notes: vec!["ABCDEFGHIJKLMNOPQRSTUVWXYZ 0123456789 rejected j J f".into(), "Japan jump fjord".into()], width: 500, panels: vec![] };
    std::fs::write("/tmp/glyphs.png", f.png().unwrap()).unwrap();
}
