// Writes OpenIGTLink messages packed by the reference library to stdout, one after
// another, with fixed contents, so that navapp's codec can be checked byte for byte.
// Build: g++ -I/usr/include/openigtlink pack_messages.cxx -o pack_messages -lOpenIGTLink
#include <cstdio>
#include "igtlImageMessage.h"
#include "igtlPointMessage.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTransformMessage.h"
#include "igtl_util.h"

static void Write(igtl::MessageBase* msg)
{
  msg->Pack();
  fwrite(msg->GetPackPointer(), 1, msg->GetPackSize(), stdout);
}

int main()
{
  const unsigned int sec = 1700000000u;
  const unsigned int frac = 0x80000000u;  // half a second

  // 1. TRANSFORM: a rotation of 90 degrees about z and a translation (RAS).
  igtl::TransformMessage::Pointer tr = igtl::TransformMessage::New();
  tr->SetDeviceName("Tracker");
  igtl::Matrix4x4 m;
  igtl::IdentityMatrix(m);
  m[0][0] = 0.0f; m[0][1] = -1.0f; m[1][0] = 1.0f; m[1][1] = 0.0f;
  m[0][3] = 12.5f; m[1][3] = -7.25f; m[2][3] = 100.0f;
  tr->SetMatrix(m);
  tr->SetTimeStamp(sec, frac);
  Write(tr);

  // 2. STRING
  igtl::StringMessage::Pointer st = igtl::StringMessage::New();
  st->SetDeviceName("CMD_123456");
  st->SetString("TARGETING");
  st->SetTimeStamp(sec, frac);
  Write(st);

  // 3. STATUS OK with a sub-code, as StatusClient sends it.
  igtl::StatusMessage::Pointer ok = igtl::StatusMessage::New();
  ok->SetDeviceName("CURRENT_STATUS");
  ok->SetCode(igtl::StatusMessage::STATUS_OK);
  ok->SetSubCode(128);
  ok->SetErrorName("TARGETING");
  ok->SetStatusString("This is a test to send status message.");
  ok->SetTimeStamp(sec, frac);
  Write(ok);

  // 4. STATUS with an error code and a negative sub-code.
  igtl::StatusMessage::Pointer err = igtl::StatusMessage::New();
  err->SetDeviceName("TARGET");
  err->SetCode(igtl::StatusMessage::STATUS_CONFIG_ERROR);
  err->SetSubCode(-7);
  err->SetErrorName("OUT_OF_WORKSPACE");
  err->SetStatusString("");
  err->SetTimeStamp(sec, frac);
  Write(err);

  // 5. IMAGE: 4 columns x 3 rows x 2 slices, int16, oblique, value = i + 10 j + 100 k - 50.
  igtl::ImageMessage::Pointer im = igtl::ImageMessage::New();
  int size[3] = {4, 3, 2};
  float spacing[3] = {0.5f, 0.75f, 2.0f};
  im->SetDimensions(size);
  im->SetSpacing(spacing);
  im->SetScalarType(igtl::ImageMessage::TYPE_INT16);
  // The library copies pixels as they are: say which byte order they are in.
  im->SetEndian(igtl_is_little_endian() ? igtl::ImageMessage::ENDIAN_LITTLE : igtl::ImageMessage::ENDIAN_BIG);
  im->SetDeviceName("Image");
  int svoff[3] = {0, 0, 0};
  im->SetSubVolume(size, svoff);
  im->AllocateScalars();
  igtlInt16* px = (igtlInt16*)im->GetScalarPointer();
  for (int k = 0; k < 2; k++)
    for (int j = 0; j < 3; j++)
      for (int i = 0; i < 4; i++)
        px[(k * 3 + j) * 4 + i] = (igtlInt16)(i + 10 * j + 100 * k - 50);
  igtl::Matrix4x4 im_m;
  igtl::IdentityMatrix(im_m);
  // columns: i axis (0,1,0), j axis (-1,0,0), k axis (0,0,1); centre (10,-20,30) RAS
  im_m[0][0] = 0.0f; im_m[1][0] = 1.0f; im_m[2][0] = 0.0f;
  im_m[0][1] = -1.0f; im_m[1][1] = 0.0f; im_m[2][1] = 0.0f;
  im_m[0][2] = 0.0f; im_m[1][2] = 0.0f; im_m[2][2] = 1.0f;
  im_m[0][3] = 10.0f; im_m[1][3] = -20.0f; im_m[2][3] = 30.0f;
  im->SetMatrix(im_m);
  im->SetTimeStamp(sec, frac);
  Write(im);

  // 6. POINT: two points.
  igtl::PointMessage::Pointer pt = igtl::PointMessage::New();
  pt->SetDeviceName("Points");
  for (int n = 0; n < 2; n++)
    {
    igtl::PointElement::Pointer e = igtl::PointElement::New();
    e->SetName(n == 0 ? "target" : "entry");
    e->SetGroupName("Plan");
    e->SetRGBA(255, 0, 0, 255);
    e->SetPosition(1.5f + n, -2.5f, 3.25f * (n + 1));
    e->SetRadius(2.0f);
    e->SetOwner("navapp");
    pt->AddPointElement(e);
    }
  pt->SetTimeStamp(sec, frac);
  Write(pt);
  return 0;
}
