//! The statuses print the names the logs record.

use teleop_core::mpc::MpcStatus;
use teleop_core::qp::Status;

#[test]
fn mpc_statuses_print_their_log_names() {
    let all = [
        (MpcStatus::Converged, "converged"),
        (MpcStatus::SqpIterationLimit, "sqp_iteration_limit"),
        (MpcStatus::QpIterationLimit, "qp_iteration_limit"),
        (MpcStatus::WorkBudget, "work_budget"),
        (MpcStatus::QpInfeasible, "qp_infeasible"),
        (MpcStatus::QpNumericalFailure, "qp_numerical_failure"),
        (MpcStatus::InvalidInput, "invalid_input"),
    ];
    for (status, name) in all {
        assert_eq!(status.as_str(), name);
        assert_eq!(status.to_string(), name);
    }
}

#[test]
fn qp_statuses_print_their_names() {
    let all = [
        (Status::Unsolved, "unsolved"),
        (Status::Optimal, "optimal"),
        (Status::IterationLimit, "iteration_limit"),
        (Status::Infeasible, "infeasible"),
        (Status::NumericalFailure, "numerical_failure"),
    ];
    for (status, name) in all {
        assert_eq!(status.as_str(), name);
        assert_eq!(status.to_string(), name);
    }
}
