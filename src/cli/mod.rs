//! One module per subcommand.

pub mod init_model;
pub mod sim;
