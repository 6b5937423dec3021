// Bindings of the reachability core (keypose/reach.hpp): shape checks that name the bad
// argument, GIL release around the work, ReachError as ValueError. No algorithm lives here.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include "keypose/reach.hpp"

#include <cmath>
#include <memory>
#include <string>

namespace py = pybind11;
namespace kr = keypose::reach;

namespace {

using F64 = py::array_t<double, py::array::c_style | py::array::forcecast>;
using U8 = py::array_t<std::uint8_t, py::array::c_style>;
using F32 = py::array_t<float, py::array::c_style>;

//! Checks a 2-D array with `cols` columns; returns its row count.
py::ssize_t rows_of(const F64& a, py::ssize_t cols, const char* what) {
  if (a.ndim() != 2 || a.shape(1) != cols) {
    std::string shape = "(";
    for (py::ssize_t i = 0; i < a.ndim(); ++i) {
      shape += (i ? ", " : "") + std::to_string(a.shape(i));
    }
    shape += a.ndim() == 1 ? ",)" : ")";
    throw py::value_error(std::string(what) + " must have shape (N, " + std::to_string(cols) + "), got " +
                          shape);
  }
  return a.shape(0);
}

void same_rows(py::ssize_t a, py::ssize_t b, const char* what_a, const char* what_b) {
  if (a != b) {
    throw py::value_error(std::string(what_a) + " has " + std::to_string(a) + " rows but " + what_b +
                          " has " + std::to_string(b));
  }
}

template <typename Array>
void check_output(const Array& out, py::ssize_t n, const char* what) {
  if (out.ndim() != 1 || out.shape(0) != n) {
    throw py::value_error(std::string(what) + " must be a contiguous 1-D array of " + std::to_string(n) +
                          " elements");
  }
  if (!out.writeable()) throw py::value_error(std::string(what) + " is read-only");
}

kr::Progress wrap_progress(const py::object& callback) {
  if (callback.is_none()) return {};
  return [callback](const std::string& phase, std::uint64_t done, std::uint64_t total) {
    py::gil_scoped_acquire gil;
    callback(phase, done, total);
  };
}

kr::IkOptions ik_options(int max_iterations, double position_tolerance, double orientation_tolerance,
                         bool check_collision) {
  kr::IkOptions o;
  if (max_iterations < 1) throw py::value_error("max_iterations must be >= 1");
  if (!(position_tolerance > 0) || !(orientation_tolerance > 0)) {
    throw py::value_error("IK tolerances must be positive");
  }
  o.max_iterations = max_iterations;
  o.position_tolerance = position_tolerance;
  o.orientation_tolerance = orientation_tolerance;
  o.check_collision = check_collision;
  return o;
}

py::dict header_dict(const kr::MapHeader& h, const kr::OrientationGrid& g) {
  py::dict d;
  d["robot"] = h.robot;
  d["gripper"] = h.gripper;
  d["task"] = h.task;
  d["site"] = h.site;
  d["joints"] = h.joints;
  d["base_pose"] = std::vector<double>(h.base_pose.begin(), h.base_pose.end());
  d["origin"] = std::vector<double>(h.origin.begin(), h.origin.end());
  d["resolution"] = h.resolution;
  d["dims"] = std::vector<int>(h.dims.begin(), h.dims.end());
  d["orientation_scheme"] = h.orientation_scheme == 1 ? "cubed-hypersphere-equal-angle" : "?";
  d["orientation_n"] = h.orientation_n;
  d["orientation_bins"] = g.count();
  d["max_bin_radius"] = g.max_bin_radius();
  d["mean_bin_radius"] = g.mean_bin_radius();
  d["seed"] = h.seed;
  d["fk_samples"] = h.fk_samples;
  d["ik_rounds"] = h.ik_rounds;
  d["build_seconds"] = h.build_seconds;
  d["notes"] = h.notes;
  return d;
}

}  // namespace

void register_reach(py::module_& m) {
  py::register_exception<kr::ReachError>(m, "ReachError", PyExc_ValueError);
  const kr::IkOptions reference = kr::reference_ik_defaults();  // written once, in reach.hpp
  py::dict ik_defaults;
  ik_defaults["max_iterations"] = reference.max_iterations;
  ik_defaults["position_tolerance"] = reference.position_tolerance;
  ik_defaults["orientation_tolerance"] = reference.orientation_tolerance;
  m.attr("IK_DEFAULTS") = ik_defaults;

  py::class_<kr::RobotModel, std::shared_ptr<kr::RobotModel>>(m, "ReachRobot")
      .def(py::init(
               [](const std::string& path, const std::string& site, const std::vector<std::string>& joints) {
                 kr::ModelSpec spec{site, joints};
                 py::gil_scoped_release release;
                 return std::make_shared<kr::RobotModel>(kr::RobotModel::load(path, spec));
               }),
           py::arg("path"), py::arg("site") = "", py::arg("joints") = std::vector<std::string>{})
      .def_property_readonly("dof", &kr::RobotModel::dof)
      .def_property_readonly("lower", &kr::RobotModel::lower)
      .def_property_readonly("upper", &kr::RobotModel::upper)
      .def_property_readonly(
          "info",
          [](const kr::RobotModel& r) {
            const kr::ModelInfo& i = r.info();
            py::dict d;
            d["robot"] = i.robot;
            d["gripper"] = i.gripper;
            d["task"] = i.task;
            d["site"] = i.site;
            d["path"] = i.path;
            d["joints"] = i.joints;
            d["home"] = i.home;
            d["base_pose"] = i.has_base_pose
                                 ? py::cast(std::vector<double>(i.base_pose.begin(), i.base_pose.end()))
                                 : py::none();
            d["bounds"] =
                i.has_bounds ? py::cast(std::vector<double>(i.bounds.begin(), i.bounds.end())) : py::none();
            return d;
          })
      .def(
          "fk",
          [](const kr::RobotModel& r, const F64& q, bool reference) {
            const py::ssize_t n = rows_of(q, r.dof(), "q");
            F64 pos({n, py::ssize_t(3)});
            F64 quat({n, py::ssize_t(4)});
            const double* in = q.data();
            double* p = pos.mutable_data();
            double* o = quat.mutable_data();
            const int dof = r.dof();
            {
              py::gil_scoped_release release;
              for (py::ssize_t i = 0; i < n; ++i) {
                const kr::Frame f = reference ? r.fk_reference(in + i * dof) : r.fk(in + i * dof);
                for (int a = 0; a < 3; ++a) p[3 * i + a] = f.p[a];
                kr::matrix_to_quat(f.R, o + 4 * i);
              }
            }
            return py::make_tuple(pos, quat);
          },
          py::arg("q"), py::arg("reference") = false)
      .def(
          "screen",
          [](const kr::RobotModel& r, const F64& pos, const F64& quat, double position_tolerance,
             double orientation_tolerance) {
            const py::ssize_t n = rows_of(pos, 3, "pos");
            same_rows(n, rows_of(quat, 4, "quat"), "pos", "quat");
            U8 far(n), blocked(n);
            const double* p = pos.data();
            const double* w = quat.data();
            kr::check_poses(p, w, static_cast<std::size_t>(n));
            std::uint8_t* f = far.mutable_data();
            std::uint8_t* b = blocked.mutable_data();
            {
              py::gil_scoped_release release;
              for (py::ssize_t i = 0; i < n; ++i) {
                const kr::Frame target = kr::pose_frame(p + 3 * i, w + 4 * i);
                f[i] = r.site_pose_out_of_reach(target, position_tolerance, orientation_tolerance);
                b[i] = r.site_pose_blocked(target, position_tolerance, orientation_tolerance);
              }
            }
            return py::make_tuple(far, blocked);
          },
          py::arg("pos"), py::arg("quat"), py::arg("position_tolerance"), py::arg("orientation_tolerance"))
      .def_property_readonly("anchor_range",
                             [](const kr::RobotModel& r) {
                               return py::make_tuple(r.anchor_min_distance(), r.anchor_max_distance());
                             })
      .def(
          "in_collision",
          [](const kr::RobotModel& r, const F64& q, bool reference, double depth) {
            const py::ssize_t n = rows_of(q, r.dof(), "q");
            U8 out(n);
            const double* in = q.data();
            std::uint8_t* o = out.mutable_data();
            const int dof = r.dof();
            {
              py::gil_scoped_release release;
              for (py::ssize_t i = 0; i < n; ++i) {
                o[i] =
                    reference ? r.in_collision_reference(in + i * dof, depth) : r.in_collision(in + i * dof);
              }
            }
            return out;
          },
          py::arg("q"), py::arg("reference") = false, py::arg("depth") = 0.0)
      .def(
          "ik",
          [](const kr::RobotModel& r, const F64& pos, const F64& quat, const py::object& seeds, int restarts,
             std::uint64_t seed, int max_iterations, double position_tolerance, double orientation_tolerance,
             bool check_collision) {
            const py::ssize_t n = rows_of(pos, 3, "pos");
            same_rows(n, rows_of(quat, 4, "quat"), "pos", "quat");
            F64 seed_array;
            if (!seeds.is_none()) {
              seed_array = seeds.cast<F64>();
              same_rows(n, rows_of(seed_array, r.dof(), "seeds"), "pos", "seeds");
            }
            const kr::IkOptions o =
                ik_options(max_iterations, position_tolerance, orientation_tolerance, check_collision);
            U8 ok(n);
            F64 q({n, py::ssize_t(r.dof())});
            const double* p = pos.data();
            const double* w = quat.data();
            const double* s = seeds.is_none() ? nullptr : seed_array.data();
            std::uint8_t* ok_out = ok.mutable_data();
            double* q_out = q.mutable_data();
            {
              py::gil_scoped_release release;
              kr::solve_ik_batch(r, p, w, static_cast<std::size_t>(n), s, restarts, seed, o, ok_out, q_out);
            }
            return py::make_tuple(ok, q);
          },
          py::arg("pos"), py::arg("quat"), py::arg("seeds") = py::none(), py::arg("restarts") = 8,
          py::arg("seed") = 0, py::arg("max_iterations") = reference.max_iterations,
          py::arg("position_tolerance") = reference.position_tolerance,
          py::arg("orientation_tolerance") = reference.orientation_tolerance,
          py::arg("check_collision") = true)
      .def(
          "ground_truth",
          [](const kr::RobotModel& r, const F64& pos, const F64& quat, int restarts, std::uint64_t seed,
             int max_iterations, double position_tolerance, double orientation_tolerance,
             const py::object& progress) {
            const py::ssize_t n = rows_of(pos, 3, "pos");
            same_rows(n, rows_of(quat, 4, "quat"), "pos", "quat");
            if (restarts < 1) throw py::value_error("restarts must be >= 1");
            const kr::IkOptions o =
                ik_options(max_iterations, position_tolerance, orientation_tolerance, true);
            U8 out(n);
            const double* p = pos.data();
            const double* w = quat.data();
            std::uint8_t* dst = out.mutable_data();
            const kr::Progress cb = wrap_progress(progress);
            {
              py::gil_scoped_release release;
              kr::ground_truth(r, p, w, static_cast<std::size_t>(n), restarts, seed, o, dst, cb);
            }
            return out;
          },
          py::arg("pos"), py::arg("quat"), py::arg("restarts") = 64, py::arg("seed") = 0,
          py::arg("max_iterations") = reference.max_iterations,
          py::arg("position_tolerance") = reference.position_tolerance,
          py::arg("orientation_tolerance") = reference.orientation_tolerance,
          py::arg("progress") = py::none());

  py::class_<kr::ReachMap, std::shared_ptr<kr::ReachMap>>(m, "ReachMapCore")
      .def_static(
          "load",
          [](const std::string& path) {
            py::gil_scoped_release release;
            return std::make_shared<kr::ReachMap>(kr::ReachMap::load(path));
          },
          py::arg("path"))
      .def(
          "save",
          [](const kr::ReachMap& map, const std::string& path) {
            py::gil_scoped_release release;
            map.save(path);
          },
          py::arg("path"))
      .def_property_readonly("header",
                             [](const kr::ReachMap& map) { return header_dict(map.header(), map.grid()); })
      .def_property_readonly(
          "cells",
          [](const std::shared_ptr<kr::ReachMap>& map) {
            // A read-only view of the cell values that keeps the map alive; no copy.
            py::array_t<std::uint8_t> view({static_cast<py::ssize_t>(map->size())}, {py::ssize_t(1)},
                                           map->cells().data(), py::cast(map));
            py::detail::array_proxy(view.ptr())->flags &= ~py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
            return view;
          })
      .def(
          "query",
          [](const kr::ReachMap& map, const F64& pos, const F64& quat, U8 reachable, F32 score, int min_value,
             const std::string& rule, bool interpolate, double threshold) {
            const py::ssize_t n = rows_of(pos, 3, "pos");
            same_rows(n, rows_of(quat, 4, "quat"), "pos", "quat");
            check_output(reachable, n, "reachable");
            check_output(score, n, "score");
            if (min_value < 0 || min_value > kr::kScoreMax) {
              throw py::value_error("min_value must be in [0, 127]");
            }
            if (rule != "any" && rule != "centre") {
              throw py::value_error("rule must be 'any' or 'centre', got '" + rule + "'");
            }
            const kr::CellRule cell_rule = rule == "any" ? kr::CellRule::any : kr::CellRule::centre;
            const double* p = pos.data();
            const double* w = quat.data();
            std::uint8_t* r = reachable.mutable_data();
            float* s = score.mutable_data();
            {
              py::gil_scoped_release release;
              if (interpolate) {
                map.query_interpolated(p, w, static_cast<std::size_t>(n), r, s, threshold);
              } else {
                map.query(p, w, static_cast<std::size_t>(n), r, s, min_value, cell_rule);
              }
            }
          },
          py::arg("pos"), py::arg("quat"), py::arg("reachable").noconvert(), py::arg("score").noconvert(),
          py::arg("min_value") = 1, py::arg("rule") = "any", py::arg("interpolate") = false,
          py::arg("threshold") = 0.5)
      .def(
          "query_exact",
          [](const kr::ReachMap& map, const kr::RobotModel& robot, const F64& pos, const F64& quat,
             U8 reachable, F32 score, int seeds, int max_iterations, double stall_ratio, int colliding_seeds,
             bool blocked_check, bool reach_check, int threads) {
            const py::ssize_t n = rows_of(pos, 3, "pos");
            same_rows(n, rows_of(quat, 4, "quat"), "pos", "quat");
            check_output(reachable, n, "reachable");
            check_output(score, n, "score");
            if (seeds < 1) throw py::value_error("seeds must be >= 1, got " + std::to_string(seeds));
            if (max_iterations < 1) {
              throw py::value_error("max_iterations must be >= 1, got " + std::to_string(max_iterations));
            }
            kr::ExactOptions o;
            o.seeds = seeds;
            o.ik.max_iterations = max_iterations;
            if (!(stall_ratio >= 0.0 && stall_ratio <= 1.0)) {
              throw py::value_error("stall_ratio must be in [0, 1], got " + std::to_string(stall_ratio));
            }
            if (colliding_seeds < 0) {
              throw py::value_error("colliding_seeds must be >= 0, got " + std::to_string(colliding_seeds));
            }
            o.ik.stall_ratio = stall_ratio;
            o.colliding_seeds = colliding_seeds;
            o.blocked_check = blocked_check;
            o.reach_check = reach_check;
            o.threads = threads;
            const double* p = pos.data();
            const double* w = quat.data();
            std::uint8_t* r = reachable.mutable_data();
            float* s = score.mutable_data();
            py::gil_scoped_release release;
            map.query_exact(robot, p, w, static_cast<std::size_t>(n), r, s, o);
          },
          py::arg("robot"), py::arg("pos"), py::arg("quat"), py::arg("reachable").noconvert(),
          py::arg("score").noconvert(), py::arg("seeds"), py::arg("max_iterations"), py::arg("stall_ratio"),
          py::arg("colliding_seeds"), py::arg("blocked_check"), py::arg("reach_check"), py::arg("threads"))
      .def_static("build_defaults",
                  [] {
                    const kr::BuildOptions o;
                    py::dict d;
                    d["resolution"] = o.resolution;
                    d["orientation_steps"] = o.orientation_n;
                    d["samples"] = o.fk_samples;
                    d["ik_rounds"] = o.ik_rounds;
                    d["ik_seeds"] = o.ik_seeds;
                    d["ik_iterations"] = o.ik.max_iterations;
                    return d;
                  })
      .def_static("exact_defaults",
                  [] {
                    const kr::ExactOptions o;
                    py::dict d;
                    d["seeds"] = o.seeds;
                    d["max_iterations"] = o.ik.max_iterations;
                    d["stall_ratio"] = o.ik.stall_ratio;
                    d["colliding_seeds"] = o.colliding_seeds;
                    d["blocked_check"] = o.blocked_check;
                    d["reach_check"] = o.reach_check;
                    d["position_tolerance"] = o.ik.position_tolerance;
                    d["orientation_tolerance"] = o.ik.orientation_tolerance;
                    return d;
                  })
      .def(
          "cell_of",
          [](const kr::ReachMap& map, const F64& pos, const F64& quat) {
            const py::ssize_t n = rows_of(pos, 3, "pos");
            same_rows(n, rows_of(quat, 4, "quat"), "pos", "quat");
            py::array_t<std::int64_t> out(n);
            const double* p = pos.data();
            const double* w = quat.data();
            std::int64_t* o = out.mutable_data();
            {
              py::gil_scoped_release release;
              for (py::ssize_t i = 0; i < n; ++i) {
                try {
                  o[i] = map.cell_of(p + 3 * i, w + 4 * i);
                } catch (const kr::ReachError& e) {
                  throw kr::ReachError("pose " + std::to_string(i) + ": " + e.what());
                }
              }
            }
            return out;
          },
          py::arg("pos"), py::arg("quat"))
      .def(
          "cell_centres",
          [](const kr::ReachMap& map,
             const py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>& cells) {
            if (cells.ndim() != 1) throw py::value_error("cells must be a 1-D array");
            const py::ssize_t n = cells.shape(0);
            F64 pos({n, py::ssize_t(3)});
            F64 quat({n, py::ssize_t(4)});
            const std::int64_t* c = cells.data();
            for (py::ssize_t i = 0; i < n; ++i) {
              map.cell_centre(c[i], pos.mutable_data() + 3 * i, quat.mutable_data() + 4 * i);
            }
            return py::make_tuple(pos, quat);
          },
          py::arg("cells"));

  m.def(
      "reach_orientation_bins",
      [](int n, const F64& quat) {
        const py::ssize_t rows = rows_of(quat, 4, "quat");
        const kr::OrientationGrid g(n);
        py::array_t<std::int32_t> out(rows);
        const double* w = quat.data();
        for (py::ssize_t i = 0; i < rows; ++i) {
          const double* q = w + 4 * i;
          if (q[0] == 0 && q[1] == 0 && q[2] == 0 && q[3] == 0) {
            throw py::value_error("quat row " + std::to_string(i) + " is zero");
          }
          out.mutable_data()[i] = g.bin(q);
        }
        return out;
      },
      py::arg("n"), py::arg("quat"), "Orientation bin of each xyzw quaternion (docs/reach.md).");
  m.def(
      "reach_orientation_grid",
      [](int n) {
        const kr::OrientationGrid g(n);
        F64 centres({py::ssize_t(g.count()), py::ssize_t(4)});
        for (int b = 0; b < g.count(); ++b) g.centre(b, centres.mutable_data() + 4 * b);
        py::dict d;
        d["centres"] = centres;
        d["max_bin_radius"] = g.max_bin_radius();
        d["mean_bin_radius"] = g.mean_bin_radius();
        std::vector<std::vector<int>> nb(g.count());
        for (int b = 0; b < g.count(); ++b) nb[b] = g.neighbours(b);
        d["neighbours"] = nb;
        return d;
      },
      py::arg("n"));

  m.def(
      "reach_build",
      [](const kr::RobotModel& robot, const py::dict& options, const py::object& progress) {
        kr::BuildOptions o;
        for (auto item : options) {
          const std::string key = py::str(item.first);
          const py::handle v = item.second;
          if (key == "resolution")
            o.resolution = v.cast<double>();
          else if (key == "bounds") {
            const auto b = v.cast<std::vector<double>>();
            if (b.size() != 6) throw py::value_error("bounds must hold 6 numbers (lo xyz, hi xyz)");
            std::copy(b.begin(), b.end(), o.bounds.begin());
          } else if (key == "orientation_n")
            o.orientation_n = v.cast<int>();
          else if (key == "fk_samples")
            o.fk_samples = v.cast<std::uint64_t>();
          else if (key == "ik_rounds")
            o.ik_rounds = v.cast<int>();
          else if (key == "ik_seeds")
            o.ik_seeds = v.cast<int>();
          else if (key == "ik_iterations")
            o.ik.max_iterations = v.cast<int>();
          else if (key == "threads")
            o.threads = v.cast<int>();
          else if (key == "any_point")
            o.any_point = v.cast<bool>();
          else if (key == "ik_attempts")
            o.ik_attempts = v.cast<int>();
          else if (key == "seed")
            o.seed = v.cast<std::uint64_t>();
          else if (key == "notes")
            o.notes = v.cast<std::string>();
          else
            throw py::value_error("reach_build: unknown option " + key);
        }
        const kr::Progress cb = wrap_progress(progress);
        std::vector<kr::BuildPhase> phases;
        std::shared_ptr<kr::ReachMap> map;
        {
          py::gil_scoped_release release;
          map = std::make_shared<kr::ReachMap>(kr::build_map(robot, o, cb, &phases));
        }
        py::list out;
        for (const auto& p : phases) {
          py::dict d;
          d["name"] = p.name;
          d["work"] = p.work;
          d["reached"] = p.reached;
          d["seconds"] = p.seconds;
          out.append(d);
        }
        return py::make_tuple(map, out);
      },
      py::arg("robot"), py::arg("options"), py::arg("progress") = py::none(),
      "Builds a reachability map (docs/reach.md); returns (map, phases).");
}
