// Bindings of the whole labelling (keypose/label.hpp).
#include "common.hpp"

#include <pybind11/eigen.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <memory>
#include <optional>
#include <tuple>

using namespace keypose_bindings;

namespace {

// Maps one demo's arrays without copying them (converted ones, e.g. from float32, are kept in
// owners), checking each shape; `where` names the demo in errors.
keypose::DemoInput demo_from_dict(const py::dict& demo, const std::string& where,
                                  std::vector<Array>& owners) {
  auto get = [&](const char* key, py::ssize_t cols) {
    if (!demo.contains(key)) throw py::key_error(where + ": missing '" + key + "'");
    Array a = Array::ensure(demo[key]);
    if (!a) throw py::value_error(where + ": '" + key + "' is not a numeric array");
    require_matrix(a, cols, where + ": " + key);
    owners.push_back(a);
    return a;
  };
  // Eigen maps are re-pointed by constructing them in place.
  keypose::DemoInput d;
  const Array pos = get("eef_pos", 3);
  new (&d.eef_pos) Eigen::Map<const keypose::Trajectory3>(pos.data(), pos.shape(0), 3);
  const Array quat = get("eef_quat", 4);
  new (&d.eef_quat) Eigen::Map<const keypose::QuatMatrix>(quat.data(), quat.shape(0), 4);
  const Array qpos = get("gripper_qpos", 2);
  new (&d.gripper_qpos) Eigen::Map<const keypose::GripperQpos>(qpos.data(), qpos.shape(0), 2);
  if (demo.contains("gripper_command") && !demo["gripper_command"].is_none()) {
    const Array c = Array::ensure(demo["gripper_command"]);
    if (!c) throw py::value_error(where + ": 'gripper_command' is not a numeric array");
    require_vector(c, where + ": gripper_command");
    d.gripper_command.assign(c.data(), c.data() + c.shape(0));
  }
  if (demo.contains("object_pos") && !demo["object_pos"].is_none()) {
    const Array o = get("object_pos", 3);
    new (&d.object_pos) Eigen::Map<const keypose::Trajectory3>(o.data(), o.shape(0), 3);
  }
  if (demo.contains("object_quat") && !demo["object_quat"].is_none()) {
    const Array q = get("object_quat", 4);
    new (&d.object_quat) Eigen::Map<const keypose::QuatMatrix>(q.data(), q.shape(0), 4);
  }
  if (demo.contains("joint_pos") && !demo["joint_pos"].is_none()) {
    const Array j = get("joint_pos", -1);
    new (&d.joint_pos) Eigen::Map<const keypose::RowMatrix>(j.data(), j.shape(0), j.shape(1));
  }
  return d;
}

const std::vector<std::string>& keypose_array_names() {
  static const std::vector<std::string> names = {"keyposes",          "keypose_events", "keypose_quat",
                                                 "keypose_joint_pos", "stage",          "prev_keypose",
                                                 "next_keypose"};
  return names;
}

py::object keypose_array(const keypose::DemoLabels& labels, const std::string& name) {
  const keypose::Keyposes& k = labels.keyposes;
  if (name == "keyposes") return to_numpy(k.poses);
  if (name == "keypose_events") return vector_to_numpy<std::int64_t>(labels.keypose_events);
  if (name == "keypose_quat") return to_numpy(k.quats);
  if (name == "keypose_joint_pos") return to_numpy(k.joint_pos);
  if (name == "stage") return vector_to_numpy<std::int64_t>(k.stage);
  if (name == "prev_keypose") return to_numpy(keypose::neighbour_keyposes(k, true));
  if (name == "next_keypose") return to_numpy(keypose::neighbour_keyposes(k, false));
  throw py::key_error("no keypose array '" + name + "'");
}

const std::vector<std::string>& event_array_names() {
  static const std::vector<std::string> names = {"event_types", "event_subtasks", "event_frames",
                                                 "event_source_frames", "event_matched"};
  return names;
}

py::object event_array(const std::vector<keypose::Event>& events, const std::string& name) {
  auto column = [&](auto field, auto type_tag) {
    using T = decltype(type_tag);
    std::vector<T> values;
    for (const keypose::Event& e : events) values.push_back(static_cast<T>(field(e)));
    return vector_to_numpy<T>(values);
  };
  if (name == "event_types")
    return column([](const auto& e) { return static_cast<int>(e.type); }, std::int8_t{});
  if (name == "event_subtasks") return column([](const auto& e) { return e.subtask; }, std::int64_t{});
  if (name == "event_frames") return column([](const auto& e) { return e.frame; }, std::int64_t{});
  if (name == "event_source_frames")
    return column([](const auto& e) { return e.source_frame; }, std::int64_t{});
  if (name == "event_matched") return column([](const auto& e) { return e.matched; }, bool{});
  throw py::key_error("no event array '" + name + "'");
}

// Every array name of a labelled demo, in a stable order.
std::vector<std::string> demo_array_names() {
  std::vector<std::string> names;
  for (const auto* list :
       {&motion_array_names(), &gripper_array_names(), &event_array_names(), &keypose_array_names()}) {
    names.insert(names.end(), list->begin(), list->end());
  }
  return names;
}

bool contains(const std::vector<std::string>& names, const std::string& name) {
  return std::find(names.begin(), names.end(), name) != names.end();
}

py::object demo_array(const keypose::DemoLabels& labels, const std::string& name) {
  if (!labels.labelled) throw py::key_error("demo was not labelled: no array '" + name + "'");
  if (contains(motion_array_names(), name)) return motion_array(labels.motion, name);
  if (contains(gripper_array_names(), name)) return gripper_array(labels.gripper, name);
  if (contains(event_array_names(), name)) return event_array(labels.events, name);
  if (contains(keypose_array_names(), name)) return keypose_array(labels, name);
  throw py::key_error("no array '" + name + "'");
}

}  // namespace

void register_label(py::module_& m) {
  // The result of one demo stays in C++; arrays are copied out only when asked for.
  py::class_<keypose::DemoLabels, std::shared_ptr<keypose::DemoLabels>>(
      m, "LabelledDemo", "Labels of one demo held by the core; arrays are copied on request.")
      .def_property_readonly("labelled", [](const keypose::DemoLabels& l) { return l.labelled; })
      .def_property_readonly("problems", [](const keypose::DemoLabels& l) { return l.problems; })
      .def_property_readonly(
          "notes", [](const keypose::DemoLabels& l) { return l.notes; },
          "what the alignment skipped (extra gripper intervals); not flags")
      .def_property_readonly(
          "events",
          [](const keypose::DemoLabels& l) {
            py::list out;
            for (const keypose::Event& e : l.events) {
              out.append(
                  py::make_tuple(static_cast<int>(e.type), e.subtask, e.frame, e.source_frame, e.matched));
            }
            return out;
          },
          "(primitive code, subtask, frame, source frame, matched) per event")
      .def("array_names",
           [](const keypose::DemoLabels& l) {
             return l.labelled ? demo_array_names() : std::vector<std::string>{};
           })
      .def("array", &demo_array, py::arg("name"));

  py::list primitives;
  for (int p = 0; p < keypose::kPrimitiveCount; ++p)
    primitives.append(keypose::primitive_name(static_cast<keypose::Primitive>(p)));
  m.attr("PRIMITIVES") = py::tuple(primitives);
  m.def("label_config_defaults", &label_config_defaults,
        "Defaults of every labelling parameter, by keypose.LabelConfig's field names (the C++ structs').");
  m.def(
      "label_config_problem",
      [](const py::dict& config) { return keypose::label_config_problem(label_config_from_dict(config)); },
      py::arg("config"),
      "The first range problem of a labelling configuration (keypose.LabelConfig.to_dict()), or ''.");
  m.def("label_config_choices", &label_config_choices,
        "The names of the values of the enum parameters (rules, matching), in the core's order.");

  m.def(
      "label_demos",
      [](const py::list& demos,
         const std::optional<std::vector<std::tuple<int, int, int, bool>>>& workflow_events,
         int reference_length, const py::dict& config, int threads) {
        const keypose::LabelConfig c = label_config_from_dict(config);
        if (const std::string problem = keypose::label_config_problem(c); !problem.empty()) {
          throw py::value_error("label config: " + problem);
        }
        std::vector<keypose::DemoInput> inputs;
        std::vector<Array> owners;  // keeps every mapped array alive while labelling
        inputs.reserve(demos.size());
        for (std::size_t i = 0; i < demos.size(); ++i) {
          if (!py::isinstance<py::dict>(demos[i])) {
            throw py::type_error("demos[" + std::to_string(i) + "] must be a dict of arrays");
          }
          inputs.push_back(
              demo_from_dict(demos[i].cast<py::dict>(), "demos[" + std::to_string(i) + "]", owners));
        }
        std::optional<keypose::Workflow> workflow;
        if (workflow_events) {
          workflow.emplace();
          workflow->reference_length = reference_length;
          for (const auto& [type, subtask, frame, authors_keypose] : *workflow_events) {
            if (type < 0 || type >= keypose::kPrimitiveCount) {
              throw py::value_error("workflow: primitive code " + std::to_string(type) + " is not 0.." +
                                    std::to_string(keypose::kPrimitiveCount - 1));
            }
            workflow->events.push_back(
                {static_cast<keypose::Primitive>(type), subtask, frame, authors_keypose});
          }
        }
        std::vector<std::shared_ptr<keypose::DemoLabels>> out;
        {
          py::gil_scoped_release release;
          std::vector<keypose::DemoLabels> labels =
              keypose::label_demos(inputs, workflow ? &*workflow : nullptr, c, threads);
          out.reserve(labels.size());
          for (keypose::DemoLabels& l : labels) {
            out.push_back(std::make_shared<keypose::DemoLabels>(std::move(l)));
          }
        }
        return out;
      },
      py::arg("demos"), py::arg("workflow"), py::arg("reference_length"), py::arg("config"),
      py::arg("threads") = 0,
      "Labels every demo (a list of dicts of arrays), in parallel over demos; returns one "
      "LabelledDemo per demo. workflow: a list of (primitive code, subtask, frame, authors "
      "keypose) or None for auto mode.");
}
