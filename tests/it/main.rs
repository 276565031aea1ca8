//! The integration tests, as one test binary: one link instead of one per file.

mod cli_errors;
mod collect_resume;
mod conformance;
mod dataset_store;
mod drive_env;
mod drive_expert;
mod drive_learning;
mod errors;
mod gates_drive;
mod gates_family;
mod gates_paper;
mod gates_params;
mod loop_properties;
mod nn_camera;
mod nn_drive_acceptance;
mod nn_estimators;
mod nn_fast_path;
mod nn_learning;
mod nn_mc_dropout;
mod nn_save_load;
mod reproduce_tiny;
mod score_paper;
mod uail_one_draw;
