"""bpm_jax: a JAX-accelerated, differentiable borehole propagation model.

Model D of the seed thesis (3D, push-the-bit RSS, non-ideal stabilizers with
Signorini contact in a circular hole), in scaled variables, with extensions:
bit-tilt saturation (`Params.tilt_limit`), elliptical clearances and clearance
profiles along depth, and exact 3D kinematics (``simulate(kinematics="exact")``).
"""

from . import contact as contact
from . import internal as internal
from . import kinematics as kinematics
from . import plot as plot
from ._actuation import RssSchedule as RssSchedule
from ._actuation import per_step_forces as per_step_forces
from ._actuation import rss_constant as rss_constant
from ._actuation import rss_piecewise as rss_piecewise
from ._actuation import rss_step as rss_step
from ._bha import BhaResponse as BhaResponse
from ._bha import bha_statics as bha_statics
from ._bha import contact_compliance as contact_compliance
from ._bha import green as green
from ._bit import bit_rate as bit_rate
from ._bit import hole_direction as hole_direction
from ._bit import rotate as rotate
from ._exact import ExactState as ExactState
from ._exact import ExactStepOutput as ExactStepOutput
from ._exact import ExactTrajectory as ExactTrajectory
from ._exact import exact_step as exact_step
from ._exact import high_side_toolface as high_side_toolface
from ._exact import init_exact_state as init_exact_state
from ._exact import initial_frame as initial_frame
from ._inverse import DirectionRecord as DirectionRecord
from ._inverse import FitResult as FitResult
from ._inverse import PlanResult as PlanResult
from ._inverse import SteeringTarget as SteeringTarget
from ._inverse import fit_params as fit_params
from ._inverse import plan_rss as plan_rss
from ._limit_cycle import WAVE_STATUS as WAVE_STATUS
from ._limit_cycle import RotatingWave as RotatingWave
from ._limit_cycle import spiral_branch as spiral_branch
from ._limit_cycle import spiral_limit_cycle as spiral_limit_cycle
from ._observers import FinalState as FinalState
from ._observers import Observer as Observer
from ._observers import SaveAll as SaveAll
from ._observers import StabilityMetrics as StabilityMetrics
from ._params import Params as Params
from ._profile import ClearanceProfile as ClearanceProfile
from ._profile import stabilizer_clearances as stabilizer_clearances
from ._rollout import DEFAULT_STEPS_PER_UNIT as DEFAULT_STEPS_PER_UNIT
from ._rollout import Trajectory as Trajectory
from ._rollout import simulate as simulate
from ._rollout import simulate_exact as simulate_exact
from ._stability import HOPF_STATUS as HOPF_STATUS
from ._stability import HopfPoint as HopfPoint
from ._stability import OnsetCurve as OnsetCurve
from ._stability import StabilityBoundary as StabilityBoundary
from ._stability import StabilityResult as StabilityResult
from ._stability import characteristic_matrix as characteristic_matrix
from ._stability import contact_tangent as contact_tangent
from ._stability import critical_eta_pi as critical_eta_pi
from ._stability import generator_matrix as generator_matrix
from ._stability import linear_boundaries as linear_boundaries
from ._stability import linear_stability as linear_stability
from ._stability import onset_curve as onset_curve
from ._stability import stability_boundary as stability_boundary
from ._steady import SteadyState as SteadyState
from ._steady import steady_state as steady_state
from ._step import State as State
from ._step import StepOutput as StepOutput
from ._step import init_state as init_state
from ._step import observe as observe
from ._step import step as step
from ._survey import MinimumCurvature as MinimumCurvature
from ._survey import Survey as Survey
from ._survey import WellPath as WellPath
from ._survey import angles_to_tangent as angles_to_tangent
from ._survey import direction_to_tangent as direction_to_tangent
from ._survey import minimum_curvature as minimum_curvature
from ._survey import ratio_factor as ratio_factor
from ._survey import read_survey_csv as read_survey_csv
from ._survey import survey as survey
from ._survey import survey_from_stations as survey_from_stations
from ._survey import tangent_to_angles as tangent_to_angles
from ._survey import tangent_to_direction as tangent_to_direction
from ._survey import well_path as well_path
from ._survey import write_survey_csv as write_survey_csv
from ._sweep import STATUS as STATUS
from ._sweep import SweepResult as SweepResult
from ._sweep import sweep as sweep
from ._units import FieldTrajectory as FieldTrajectory
from ._units import ScaledSetup as ScaledSetup
from ._units import Scales as Scales
from ._units import from_physical as from_physical
from ._units import to_field as to_field
from .contact import contact_residual as contact_residual
from .contact import ellipse_contact_residual as ellipse_contact_residual
from .contact import project_ellipse as project_ellipse
from .contact import single_contact as single_contact
from .contact import smooth_single_contact as smooth_single_contact
from .contact import solve_contact as solve_contact
from .contact import solve_contact_ellipse as solve_contact_ellipse

__version__ = "0.1.0"
