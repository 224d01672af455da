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
