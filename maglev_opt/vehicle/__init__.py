"""The vehicle's models: its layout (magnets, frames), the worksheet's eq. 29-32, the coupled car and its modes, the controller's channels,
the nonlinear magnets and ride quality. The study that evaluates a design on them is the vehicle job (:mod:`maglev_opt.jobs.vehicle`).

The names below are imported on first use (PEP 562): a job that needs one of them (the tuner needs
``lead_channel``) does not import scipy.signal and scipy.integrate for the ride and the nonlinear models.
"""

from ..lazy import lazy_exports

#: The private module -> the public names it defines.
_MODULES = {
    "._coupled": ("coupled_vehicle", "coupled_vehicle_function"),
    "._drift": ("force_free_wander", "frequency_rms"),
    "._geometry": ("DOF_NAMES", "N_MODULES", "BodyInertia", "MagnetGeometry", "ModuleLayout", "VehicleBody", "VehicleLayout", "body_inertia",
                   "canted_geometry", "magnet_geometry", "roll_spring", "vehicle_body", "vehicle_layout", "worksheet_layout"),
    "._channels": ("GAIN_NAMES", "Channel", "Controller", "channel_plant", "channel_set", "lead_channel"),
    "._modes": ("ModalBlock", "ModalDecomposition", "TuningMode", "VehicleMode", "bare_controller", "decompose_modes", "tuning_modes"),
    "._integrate": ("CONTACT",),
    "._nonlinear": ("CIRCUIT_UNITS", "NONLINEAR_UNITS", "NonlinearResult", "controller_matrices", "simulate_nonlinear_module"),
    "._nonlinear_vehicle": ("AGREEMENT_TOLERANCE", "NONLINEAR_VEHICLE_UNITS", "VEHICLE_CIRCUIT_UNITS", "GuidewaySteps", "NonlinearVehicleModel",
                            "NonlinearVehicleResult", "input_segments", "linear_agreement", "linear_response", "nonlinear_vehicle_scenarios",
                            "scaled_scenario", "simulate_nonlinear_vehicle", "small_signal_agreement", "small_signal_scenarios",
                            "SMALL_SIGNAL_OPTIONS"),
    "._passing": ("PassingStep", "passing_step"),
    "._sampled_car": ("SAMPLED_CAR_UNITS", "AnalogCar", "SampledCar", "SampledCarResponse", "analog_car", "sampled_car",
                      "simulate_sampled_car"),
    "._ride": ("RIDE_UNITS", "RideModel", "RideQuality", "comfort_reaction", "monte_carlo_rms", "ride_model", "ride_quality", "wk_weighting"),
    "._scenarios": ("vehicle_scenarios",),
    "._structure": ("ForceFreeSplit", "force_free_split", "marginal_modes", "quotient"),
    "._worksheet": ("worksheet_vehicle", "worksheet_vehicle_function"),
}
__all__, __getattr__, __dir__ = lazy_exports(__name__, globals(), _MODULES)
