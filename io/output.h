// Result writers (io stage). Files are written atomically: a temporary file next to
// the target, then rename, so a failed run leaves no half-written file.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "io/config.h"
#include "io/paths.h"
#include "model/modal.h"
#include "model/orders.h"
#include "model/simulator.h"

namespace flywheel {

nlohmann::json SimulationJson(const EngineConfig& cfg, const OperatingPoint& op, const PeriodicResult& r,
                              const TraceSignals& s);
// Columns: theta_deg, time_s, speed_rpm (encoder), then per mass <name>_angle_rad,
// <name>_speed_rpm, then per element <name>_torque_Nm.
std::string SimulationCsv(const EngineConfig& cfg, const PeriodicResult& r, const TraceSignals& s);

nlohmann::json ModalJson(const EngineConfig& cfg, const ModalResult& r);
nlohmann::json OrdersJson(const OrderSpectrum& s, const std::string& unit);

// Everything the SciPy peer needs to evaluate the same right-hand side: resolved
// parameter values, the pressure spline (knots, values, slopes) and the periodic
// initial state.
nlohmann::json ExportModel(const EngineConfig& cfg, const OperatingPoint& op, const PeriodicResult& r,
                           const SolverOptions& opt);

}  // namespace flywheel
