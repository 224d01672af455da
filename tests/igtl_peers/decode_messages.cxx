// Reads OpenIGTLink messages from stdin (a concatenated stream), unpacks each with
// the reference library, CRC checked, and prints what it decoded, one "key: value"
// line per field, so that tests can check what navapp's encoder produced.
// Build: g++ -I/usr/include/openigtlink decode_messages.cxx -o decode_messages -lOpenIGTLink
#include <cstdio>
#include <cstring>
#include <vector>
#include <iostream>
#include <iomanip>
#include "igtlImageMessage.h"
#include "igtlMessageHeader.h"
#include "igtlPointMessage.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTransformMessage.h"
#include "igtl_util.h"

static bool ReadBody(igtl::MessageBase* msg)
{
  size_t n = msg->GetPackBodySize();
  return fread(msg->GetPackBodyPointer(), 1, n, stdin) == n;
}

int main()
{
  std::cout << std::setprecision(9);
  igtl::MessageHeader::Pointer header = igtl::MessageHeader::New();
  while (true)
    {
    header->InitPack();
    size_t r = fread(header->GetPackPointer(), 1, header->GetPackSize(), stdin);
    if (r != (size_t)header->GetPackSize()) break;
    header->Unpack();
    unsigned int sec = 0, frac = 0;
    header->GetTimeStamp(&sec, &frac);
    const char* type = header->GetDeviceType();
    std::cout << "message: " << type << " " << header->GetDeviceName() << std::endl;
    std::cout << "timestamp: " << sec << " " << frac << std::endl;
    igtl::MessageBase::Pointer any;
    int c = 0;
    if (strcmp(type, "TRANSFORM") == 0)
      {
      igtl::TransformMessage::Pointer m = igtl::TransformMessage::New();
      m->SetMessageHeader(header); m->AllocatePack();
      if (!ReadBody(m)) break;
      c = m->Unpack(1);
      igtl::Matrix4x4 mat; m->GetMatrix(mat);
      std::cout << "matrix:";
      for (int i = 0; i < 4; i++) for (int j = 0; j < 4; j++) std::cout << " " << mat[i][j];
      std::cout << std::endl;
      }
    else if (strcmp(type, "STRING") == 0)
      {
      igtl::StringMessage::Pointer m = igtl::StringMessage::New();
      m->SetMessageHeader(header); m->AllocatePack();
      if (!ReadBody(m)) break;
      c = m->Unpack(1);
      std::cout << "encoding: " << m->GetEncoding() << std::endl;
      std::cout << "string: " << m->GetString() << std::endl;
      }
    else if (strcmp(type, "STATUS") == 0)
      {
      igtl::StatusMessage::Pointer m = igtl::StatusMessage::New();
      m->SetMessageHeader(header); m->AllocatePack();
      if (!ReadBody(m)) break;
      c = m->Unpack(1);
      std::cout << "code: " << m->GetCode() << std::endl;
      std::cout << "subcode: " << m->GetSubCode() << std::endl;
      std::cout << "error_name: " << m->GetErrorName() << std::endl;
      std::cout << "status_string: " << m->GetStatusString() << std::endl;
      }
    else if (strcmp(type, "IMAGE") == 0)
      {
      igtl::ImageMessage::Pointer m = igtl::ImageMessage::New();
      m->SetMessageHeader(header); m->AllocatePack();
      if (!ReadBody(m)) break;
      c = m->Unpack(1);
      int size[3]; float sp[3]; float t[3], s[3], n[3], p[3];
      m->GetDimensions(size); m->GetSpacing(sp); m->GetNormals(t, s, n); m->GetOrigin(p);
      std::cout << "scalar_type: " << m->GetScalarType() << std::endl;
      std::cout << "endian: " << m->GetEndian() << std::endl;
      std::cout << "coordinate: " << m->GetCoordinateSystem() << std::endl;
      std::cout << "size: " << size[0] << " " << size[1] << " " << size[2] << std::endl;
      std::cout << "spacing: " << sp[0] << " " << sp[1] << " " << sp[2] << std::endl;
      std::cout << "normals: " << t[0] << " " << t[1] << " " << t[2] << " " << s[0] << " "
                << s[1] << " " << s[2] << " " << n[0] << " " << n[1] << " " << n[2] << std::endl;
      std::cout << "origin: " << p[0] << " " << p[1] << " " << p[2] << std::endl;
      // Sum of pixel values and of value * (index + 1), read in the message's byte order.
      long long count = (long long)size[0] * size[1] * size[2];
      double sum = 0.0, weighted = 0.0;
      for (long long q = 0; q < count; q++)
        {
        double v = 0.0;
        unsigned char* b = (unsigned char*)m->GetScalarPointer();
        int es = m->GetScalarSize();
        unsigned char tmp[8];
        for (int e = 0; e < es; e++)
          tmp[e] = (m->GetEndian() == igtl::ImageMessage::ENDIAN_BIG) == (igtl_is_little_endian() != 0)
                   ? b[q * es + (es - 1 - e)] : b[q * es + e];
        switch (m->GetScalarType())
          {
          case igtl::ImageMessage::TYPE_INT8: v = *(igtlInt8*)tmp; break;
          case igtl::ImageMessage::TYPE_UINT8: v = *(igtlUint8*)tmp; break;
          case igtl::ImageMessage::TYPE_INT16: v = *(igtlInt16*)tmp; break;
          case igtl::ImageMessage::TYPE_UINT16: v = *(igtlUint16*)tmp; break;
          case igtl::ImageMessage::TYPE_INT32: v = *(igtlInt32*)tmp; break;
          case igtl::ImageMessage::TYPE_UINT32: v = *(igtlUint32*)tmp; break;
          case igtl::ImageMessage::TYPE_FLOAT32: v = *(igtlFloat32*)tmp; break;
          case igtl::ImageMessage::TYPE_FLOAT64: v = *(igtlFloat64*)tmp; break;
          }
        sum += v; weighted += v * (double)(q + 1);
        }
      std::cout << std::setprecision(17) << "pixel_sum: " << sum << std::endl;
      std::cout << "pixel_weighted_sum: " << weighted << std::setprecision(9) << std::endl;
      }
    else if (strcmp(type, "POINT") == 0)
      {
      igtl::PointMessage::Pointer m = igtl::PointMessage::New();
      m->SetMessageHeader(header); m->AllocatePack();
      if (!ReadBody(m)) break;
      c = m->Unpack(1);
      for (int i = 0; i < m->GetNumberOfPointElement(); i++)
        {
        igtl::PointElement::Pointer e; m->GetPointElement(i, e);
        float pos[3]; e->GetPosition(pos);
        std::cout << "point: " << e->GetName() << " " << pos[0] << " " << pos[1] << " " << pos[2] << std::endl;
        }
      }
    else
      {
      std::vector<char> skip(header->GetBodySizeToRead());
      if (fread(skip.data(), 1, skip.size(), stdin) != skip.size()) break;
      std::cout << "skipped" << std::endl;
      continue;
      }
    std::cout << "crc_ok: " << ((c & igtl::MessageHeader::UNPACK_BODY) ? 1 : 0) << std::endl;
    }
  std::cout << "end" << std::endl;
  return 0;
}
