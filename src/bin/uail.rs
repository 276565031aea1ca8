fn main() {
    std::process::exit(uail::cli::main());
}
