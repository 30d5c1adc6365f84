//! Compiles `robopt/v1/*.proto` with protox (pure Rust, so no system `protoc` is needed),
//! writes the encoded descriptor set for server reflection, and generates tonic/prost code.

use prost::Message;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protos = ["robopt/v1/optimizer.proto"];
    for proto in protos {
        println!("cargo:rerun-if-changed={proto}");
    }
    let descriptors = protox::compile(protos, ["."])?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    // `compile_fds` does not write the descriptor file itself; reflection needs it.
    std::fs::write(out_dir.join("robopt_descriptor.bin"), descriptors.encode_to_vec())?;
    tonic_prost_build::configure().build_server(true).build_client(true).compile_fds(descriptors)?;
    Ok(())
}
