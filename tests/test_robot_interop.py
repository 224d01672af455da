"""The BRP link against programs built on the OpenIGTLink reference library, both ways.

Two small C++ programs (sources below, compiled into a temporary folder with g++
against ``libopenigtlink-dev``):

- ``brp_navigation`` plays the navigation side from a script against the
  :class:`VirtualRobot`: it sends STRING and TRANSFORM messages packed by the reference
  library and prints every answer after checking its CRC with the reference
  unpacker; the test checks the answers' order, codes, error names and RAS matrices.
- ``brp_robot`` is a minimal robot (it accepts everything) answering as the protocol
  promises; :class:`RobotLink` drives it and must read its reference-packed answers
  (outcomes, REACHABLE_TARGET and CURRENT_POSITION converted from RAS).

Skipped, with the reason, when g++ or the library is missing.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from navapp.geometry import make_rigid, matrix_lps_to_ras, orthonormal_frame
from navapp.robot.kinematics import JointState
from navapp.robot.link import RobotLink
from navapp.robot.protocol import Code, Workphase
from navapp.robot.virtual_robot import VirtualRobot

pytestmark = pytest.mark.interop

ROBOT_SOURCE = r"""
// A minimal BRP robot written against the OpenIGTLink reference library: it accepts one
// navigation client and answers every request the way the protocol promises (it accepts
// everything; no state machine). Prints "GOT <type> <device> ..." for each request.
// Usage: brp_robot PORT
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <string>

#include "igtlMessageHeader.h"
#include "igtlServerSocket.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTransformMessage.h"

static void SendString(igtl::Socket* s, const std::string& name, const std::string& text) {
  igtl::StringMessage::Pointer m = igtl::StringMessage::New();
  m->SetDeviceName(name.c_str());
  m->SetString(text.c_str());
  m->Pack();
  s->Send(m->GetPackPointer(), m->GetPackSize());
}

static void SendStatus(igtl::Socket* s, const std::string& name, int code, const std::string& error) {
  igtl::StatusMessage::Pointer m = igtl::StatusMessage::New();
  m->SetDeviceName(name.c_str());
  m->SetCode(code);
  m->SetSubCode(0);
  m->SetErrorName(error.c_str());
  m->SetStatusString("");
  m->Pack();
  s->Send(m->GetPackPointer(), m->GetPackSize());
}

static void SendTransform(igtl::Socket* s, const std::string& name, igtl::Matrix4x4& mat) {
  igtl::TransformMessage::Pointer m = igtl::TransformMessage::New();
  m->SetDeviceName(name.c_str());
  m->SetMatrix(mat);
  m->Pack();
  s->Send(m->GetPackPointer(), m->GetPackSize());
}

int main(int argc, char* argv[]) {
  if (argc != 2) {
    std::cerr << "usage: brp_robot PORT" << std::endl;
    return 2;
  }
  igtl::ServerSocket::Pointer server = igtl::ServerSocket::New();
  if (server->CreateServer(atoi(argv[1])) < 0) {
    std::cerr << "cannot listen" << std::endl;
    return 1;
  }
  std::cout << "LISTENING" << std::endl;
  igtl::Socket::Pointer s;
  while (!s) s = server->WaitForConnection(1000);
  std::cout << "CONNECTED" << std::endl;
  // The tip pose this robot always reports (RAS): a rotation about z and a translation.
  igtl::Matrix4x4 tip;
  igtl::IdentityMatrix(tip);
  tip[0][0] = 0; tip[0][1] = -1; tip[1][0] = 1; tip[1][1] = 0;
  tip[0][3] = 11; tip[1][3] = -22; tip[2][3] = 33;
  while (true) {
    igtl::MessageHeader::Pointer h = igtl::MessageHeader::New();
    h->InitPack();
    int r = s->Receive(h->GetPackPointer(), h->GetPackSize());
    if (r != h->GetPackSize()) break;
    h->Unpack();
    std::string type = h->GetDeviceType();
    std::string name = h->GetDeviceName();
    if (type == "STRING") {
      igtl::StringMessage::Pointer m = igtl::StringMessage::New();
      m->SetMessageHeader(h);
      m->AllocatePack();
      s->Receive(m->GetPackBodyPointer(), m->GetPackBodySize());
      if (!(m->Unpack(1) & igtl::MessageHeader::UNPACK_BODY)) { std::cout << "CRCFAIL" << std::endl; continue; }
      std::string text = m->GetString();
      std::cout << "GOT STRING " << name << " " << text << std::endl;
      if (name.compare(0, 4, "CMD_") == 0) {
        std::string id = name.substr(4);
        SendString(s, "ACK_" + id, text);
        SendStatus(s, "CURRENT_STATUS", 1, text);
        SendStatus(s, text, 1, "");
      } else if (name == "CURRENT_POSITION") {
        SendTransform(s, "CURRENT_POSITION", tip);
        SendString(s, "IS_IN_TARGETING_POS", "1");
        SendString(s, "HAS_REACHED_TARGET", "0");
      } else {
        SendStatus(s, "ACK_" + name, 0, "");
      }
    } else if (type == "TRANSFORM") {
      igtl::TransformMessage::Pointer m = igtl::TransformMessage::New();
      m->SetMessageHeader(h);
      m->AllocatePack();
      s->Receive(m->GetPackBodyPointer(), m->GetPackBodySize());
      if (!(m->Unpack(1) & igtl::MessageHeader::UNPACK_BODY)) { std::cout << "CRCFAIL" << std::endl; continue; }
      igtl::Matrix4x4 mat;
      m->GetMatrix(mat);
      std::cout << "GOT TRANSFORM " << name;
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 4; ++j) std::cout << " " << mat[i][j];
      std::cout << std::endl;
      std::string prefix = name.substr(0, name.find('_') + 1);
      std::string id = name.substr(prefix.size());
      if (prefix == "CLB_") {
        SendTransform(s, "ACK_" + id, mat);
        SendStatus(s, "CALIBRATION", 1, "");
      } else if (prefix == "TGT_") {
        SendTransform(s, "ACK_" + id, mat);
        SendStatus(s, "TARGET", 1, "");
        SendTransform(s, "REACHABLE_TARGET", mat);
      } else if (prefix == "NPOS_") {
        SendStatus(s, "ACK_" + id, 1, "REACHABLE");
      }
    } else {
      s->Skip(h->GetBodySizeToRead(), 0);
    }
  }
  s->CloseSocket();
  return 0;
}
"""

CLIENT_SOURCE = r"""
// A scripted BRP navigation client written against the OpenIGTLink reference library.
// Usage: brp_navigation HOST PORT < script
// Script lines:  STRING <device> <text> <expect>
//                TRANSFORM <device> <12 numbers: 3 rotation columns, translation (RAS)> <expect>
// After sending a line's message it prints every received message ("RECV ...") until one
// named <expect> arrives (or 3 s pass: "TIMEOUT <expect>"). CRC is checked on every message.
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <sstream>
#include <string>

#include "igtlClientSocket.h"
#include "igtlMessageHeader.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTransformMessage.h"

static int ReceiveAll(igtl::Socket* s, void* data, int length) {
  char* p = static_cast<char*>(data);
  int got = 0;
  while (got < length) {
    int r = s->Receive(p + got, length - got);
    if (r <= 0) return r;
    got += r;
  }
  return got;
}

static std::string ReceiveOne(igtl::Socket* s, bool* timed_out) {
  igtl::MessageHeader::Pointer header = igtl::MessageHeader::New();
  header->InitPack();
  int r = ReceiveAll(s, header->GetPackPointer(), header->GetPackSize());
  *timed_out = (r < 0);
  if (r <= 0) return "";
  header->Unpack();
  std::string type = header->GetDeviceType();
  std::string name = header->GetDeviceName();
  std::ostringstream out;
  if (type == "STRING") {
    igtl::StringMessage::Pointer m = igtl::StringMessage::New();
    m->SetMessageHeader(header);
    m->AllocatePack();
    ReceiveAll(s, m->GetPackBodyPointer(), m->GetPackBodySize());
    if (!(m->Unpack(1) & igtl::MessageHeader::UNPACK_BODY)) return "CRCFAIL " + name;
    out << "RECV STRING " << name << " " << m->GetString();
  } else if (type == "STATUS") {
    igtl::StatusMessage::Pointer m = igtl::StatusMessage::New();
    m->SetMessageHeader(header);
    m->AllocatePack();
    ReceiveAll(s, m->GetPackBodyPointer(), m->GetPackBodySize());
    if (!(m->Unpack(1) & igtl::MessageHeader::UNPACK_BODY)) return "CRCFAIL " + name;
    out << "RECV STATUS " << name << " " << m->GetCode() << " " << m->GetSubCode() << " ["
        << m->GetErrorName() << "] [" << m->GetStatusString() << "]";
  } else if (type == "TRANSFORM") {
    igtl::TransformMessage::Pointer m = igtl::TransformMessage::New();
    m->SetMessageHeader(header);
    m->AllocatePack();
    ReceiveAll(s, m->GetPackBodyPointer(), m->GetPackBodySize());
    if (!(m->Unpack(1) & igtl::MessageHeader::UNPACK_BODY)) return "CRCFAIL " + name;
    igtl::Matrix4x4 mat;
    m->GetMatrix(mat);
    out << "RECV TRANSFORM " << name;
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) out << " " << mat[i][j];
  } else {
    s->Skip(header->GetBodySizeToRead(), 0);
    out << "RECV " << type << " " << name;
  }
  return out.str();
}

int main(int argc, char* argv[]) {
  if (argc != 3) {
    std::cerr << "usage: brp_navigation HOST PORT < script" << std::endl;
    return 2;
  }
  igtl::ClientSocket::Pointer socket = igtl::ClientSocket::New();
  if (socket->ConnectToServer(argv[1], atoi(argv[2])) != 0) {
    std::cerr << "cannot connect" << std::endl;
    return 1;
  }
  socket->SetReceiveTimeout(3000);
  std::string line;
  while (std::getline(std::cin, line)) {
    std::istringstream in(line);
    std::string kind, device;
    in >> kind >> device;
    std::string expect;
    if (kind == "STRING") {
      std::string text;
      in >> text >> expect;
      igtl::StringMessage::Pointer m = igtl::StringMessage::New();
      m->SetDeviceName(device.c_str());
      m->SetString(text.c_str());
      m->Pack();
      socket->Send(m->GetPackPointer(), m->GetPackSize());
    } else if (kind == "TRANSFORM") {
      float v[12];
      for (int i = 0; i < 12; ++i) in >> v[i];
      in >> expect;
      igtl::Matrix4x4 mat;
      igtl::IdentityMatrix(mat);
      for (int c = 0; c < 4; ++c)
        for (int r = 0; r < 3; ++r) mat[r][c] = v[3 * c + r];
      igtl::TransformMessage::Pointer m = igtl::TransformMessage::New();
      m->SetDeviceName(device.c_str());
      m->SetMatrix(mat);
      m->Pack();
      socket->Send(m->GetPackPointer(), m->GetPackSize());
    } else {
      continue;
    }
    std::cout << "SENT " << kind << " " << device << std::endl;
    while (true) {
      bool timed_out = false;
      std::string got = ReceiveOne(socket, &timed_out);
      if (got.empty()) {
        std::cout << (timed_out ? "TIMEOUT " : "CLOSED ") << expect << std::endl;
        break;
      }
      std::cout << got << std::endl;
      std::istringstream parts(got);
      std::string recv, type, name;
      parts >> recv >> type >> name;
      if (name == expect) break;
    }
  }
  socket->CloseSocket();
  return 0;
}
"""


def _compile(folder: Path, name: str, source: str) -> Path:
    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("g++ is not installed")
    if not Path("/usr/include/openigtlink/igtlStringMessage.h").exists():
        pytest.skip("libopenigtlink-dev is not installed")
    (folder / f"{name}.cxx").write_text(source)
    exe = folder / name
    build = subprocess.run(
        [gxx, "-I/usr/include/openigtlink", f"{name}.cxx", "-o", str(exe), "-lOpenIGTLink"],
        cwd=folder,
        capture_output=True,
        text=True,
        timeout=120,
    )
    if build.returncode != 0:
        pytest.skip(f"cannot build {name}: {build.stderr[-400:]}")
    return exe


@pytest.fixture(scope="module")
def cpp_folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("brp_cpp")


@pytest.fixture(scope="module")
def brp_client(cpp_folder) -> Path:
    return _compile(cpp_folder, "brp_navigation", CLIENT_SOURCE)


@pytest.fixture(scope="module")
def brp_robot(cpp_folder) -> Path:
    return _compile(cpp_folder, "brp_robot", ROBOT_SOURCE)


def _wire(matrix_ras: np.ndarray) -> str:
    """12 numbers: rotation columns then translation, as the TRANSFORM body orders them."""
    m = np.asarray(matrix_ras, dtype=np.float64)
    return " ".join(f"{v:.9g}" for v in [*m[:3, 0], *m[:3, 1], *m[:3, 2], *m[:3, 3]])


def _run(exe: Path, port: int, script: list[str]) -> list[str]:
    done = subprocess.run(
        [str(exe), "127.0.0.1", str(port)],
        input="\n".join(script) + "\n",
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines()


def _answers(lines: list[str], device: str) -> list[list[str]]:
    """The received messages after ``SENT ... device`` up to the next SENT."""
    out, inside = [], False
    for line in lines:
        if line.startswith("SENT "):
            inside = line.split()[2] == device
            continue
        if inside:
            out.append(line.split(" ", 3) if line.startswith("RECV STRING") else line.split())
    return out


def _matrix(fields: list[str]) -> np.ndarray:
    return np.array([float(v) for v in fields[3:19]]).reshape(4, 4)


def test_reference_navigation_client_drives_the_virtual_robot(brp_client, no_thread_leak):
    robot = VirtualRobot().start()
    try:
        rot = orthonormal_frame([0.2, -0.1, 1.0], hint=[1.0, 0.2, 0.0])
        clb_lps = make_rigid(rot, [15.0, -10.0, -90.0])
        clb_ras = matrix_lps_to_ras(clb_lps)
        pose_lps = clb_lps @ robot.kinematics.forward(JointState(12.0, -8.0, 6.0, -9.0, 55.0))
        target_ras = matrix_lps_to_ras(pose_lps)
        far_ras = matrix_lps_to_ras(clb_lps @ robot.kinematics.forward(JointState(depth_mm=400)))
        skew = clb_ras.copy()
        skew[:3, 0] *= 1.02
        script = [
            "STRING CMD_000001 START_UP START_UP",
            "STRING CMD_000002 PLANNING CURRENT_STATUS",
            "STRING CMD_000003 CALIBRATION CALIBRATION",
            f"TRANSFORM CLB_000004 {_wire(skew)} CALIBRATION",
            f"TRANSFORM CLB_000005 {_wire(clb_ras)} CALIBRATION",
            "STRING CMD_000006 PLANNING PLANNING",
            "STRING CMD_000007 TARGETING TARGETING",
            f"TRANSFORM TGT_000008 {_wire(target_ras)} REACHABLE_TARGET",
            f"TRANSFORM TGT_000009 {_wire(far_ras)} TARGET",
            "STRING CURRENT_POSITION CURRENT_POSITION HAS_REACHED_TARGET",
            "STRING HELLO world ACK_HELLO",
        ]
        lines = _run(brp_client, robot.port, script)
        assert not [x for x in lines if x.startswith(("CRCFAIL", "TIMEOUT", "CLOSED"))], lines

        assert _answers(lines, "CMD_000001") == [
            ["RECV", "STRING", "ACK_000001", "START_UP"],
            ["RECV", "STATUS", "CURRENT_STATUS", "1", "0", "[START_UP]", "[]"],
            ["RECV", "STATUS", "START_UP", "1", "0", "[]", "[]"],
        ]
        refused = _answers(lines, "CMD_000002")
        assert refused[0] == ["RECV", "STRING", "ACK_000002", "PLANNING"]
        assert refused[1][2:6] == ["CURRENT_STATUS", "5", "0", "[START_UP]"]

        bad = _answers(lines, "CLB_000004")
        assert bad[0][2] == "ACK_000004"
        assert np.allclose(_matrix(bad[0]), skew, atol=1e-4)  # the echo
        assert bad[1][2:4] == ["CALIBRATION", "10"]
        good = _answers(lines, "CLB_000005")
        assert good[1][2:4] == ["CALIBRATION", "1"]
        assert np.allclose(robot.calibration_lps, clb_lps, atol=1e-5)

        target = _answers(lines, "TGT_000008")
        assert [a[2] for a in target] == ["ACK_000008", "TARGET", "REACHABLE_TARGET"]
        assert target[1][3] == "1"
        reach = _matrix(target[2])
        assert np.allclose(reach[:3, 3], target_ras[:3, 3], atol=1e-3)
        assert np.allclose(reach[:3, 2], target_ras[:3, 2], atol=1e-5)

        far = _answers(lines, "TGT_000009")
        assert [a[2] for a in far] == ["ACK_000009", "TARGET"]
        assert far[1][3] == "10"

        poll = _answers(lines, "CURRENT_POSITION")
        names = [a[2] for a in poll]
        assert names[-3:] == ["CURRENT_POSITION", "IS_IN_TARGETING_POS", "HAS_REACHED_TARGET"]
        home = matrix_lps_to_ras(clb_lps @ robot.kinematics.forward(JointState()))
        position = _matrix(poll[names.index("CURRENT_POSITION")])
        assert np.allclose(position[:3, 3], home[:3, 3], atol=1e-3)

        unknown = _answers(lines, "HELLO")
        assert unknown[0][2:4] == ["ACK_HELLO", "0"]
        assert robot.joints == JointState()  # nothing in that script moves the robot
    finally:
        robot.stop()


def test_robot_link_drives_a_reference_library_robot(brp_robot, no_thread_leak):
    import socket
    import threading
    import time

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    proc = subprocess.Popen([str(brp_robot), str(port)], stdout=subprocess.PIPE, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    link = RobotLink("127.0.0.1", port, timeout_s=3.0)
    try:
        deadline = time.monotonic() + 10
        while not link.connect(0.5) and time.monotonic() < deadline:
            pass
        assert link.is_connected
        out = link.start_up()
        assert out.accepted and out.phase is Workphase.START_UP
        assert out.waited_for == ("ACK_" + out.query_id, "CURRENT_STATUS", "START_UP")
        assert link.calibration().accepted
        clb = make_rigid(orthonormal_frame([0.0, 0.3, 1.0]), [5.0, -6.0, 7.0])
        assert link.send_calibration(clb).accepted
        target = make_rigid(orthonormal_frame([0.2, -0.1, 1.0]), [10.0, 20.0, 30.0])
        out = link.send_target(target)
        assert out.accepted and out.code == Code.OK
        assert np.allclose(out.pose_lps, target, atol=1e-5)  # LPS -> RAS -> LPS
        out = link.poll_position()
        assert out.accepted
        tip_ras = np.array([[0, -1, 0, 11], [1, 0, 0, -22], [0, 0, 1, 33], [0, 0, 0, 1.0]])
        assert np.allclose(link.position.pose_lps, matrix_lps_to_ras(tip_ras), atol=1e-6)
        time.sleep(0.05)
        assert link.position.in_targeting_position is True
        assert link.position.reached_target is False
        assert link.send_needle_pose(target).accepted
        assert link.stop().accepted
    finally:
        link.close()
        proc.wait(timeout=10)
        reader.join(5)
    got = [x.split()[:3] for x in lines if x.startswith("GOT")]
    kinds = [g[2].split("_")[0] for g in got]
    assert kinds == ["CMD", "CMD", "CLB", "TGT", "CURRENT", "NPOS", "CMD"]
    texts = [x.split()[3] for x in lines if x.startswith("GOT STRING CMD_")]
    assert texts == ["START_UP", "CALIBRATION", "STOP"]
    # The calibration arrived in RAS on the wire.
    clb_line = next(x for x in lines if x.startswith("GOT TRANSFORM CLB_"))
    wire = np.array([float(v) for v in clb_line.split()[3:]]).reshape(3, 4)
    assert np.allclose(wire, matrix_lps_to_ras(clb)[:3], atol=1e-5)
