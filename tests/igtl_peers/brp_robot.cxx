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
