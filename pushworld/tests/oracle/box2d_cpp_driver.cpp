// Oracle for tests/reference/box2d_cpp_oracle.txt: the push episodes of push_world.py
// (generate_simudata3.py / generate_simudata4.py) written against Box2D 2.3.0's C++ API.
//
// It is not built by cargo. To regenerate the oracle file:
//   1. get Box2D 2.3.0's sources (for example the Box2D/ folder of pybox2d's sdist
//      Box2D-2.3.2.tar.gz, which bundles 2.3.0) and, in Common/b2Settings.h, comment out
//      `#define USE_EXCEPTIONS` (it needs Python.h);
//   2. g++ -O2 -std=c++11 -DNDEBUG -I<dir holding Box2D/> box2d_cpp_driver.cpp \
//        $(find <dir>/Box2D -name '*.cpp') -o driver
//      (baseline x86-64: no -march=native, no -ffp-contract=fast, which would fuse
//      multiply-adds and change the bits);
//   3. python3 make_inputs.py 600 2026 > inputs.txt
//      ./driver < inputs.txt | paste -d' ' inputs.txt - > ../reference/box2d_cpp_oracle.txt
//
// Input lines: mode r_x r_y t_r theta n_x n_y (theta is ignored by mode 3).
// Output lines: obj_x obj_y hand_x hand_y hand_angle n, with n = int(10 t_r) as Python's int().
#include <Box2D/Box2D.h>
#include <cmath>
#include <cstdio>

static void run(int mode, double rx, double ry, double tr, double theta, double nx, double ny) {
  b2World world(b2Vec2(0, 0));  // doSleep = True in push_world.py, Box2D's default
  b2BodyDef table_def;
  b2Body* table = world.CreateBody(&table_def);
  b2PolygonShape table_box;
  table_box.SetAsBox(500, 500);
  b2FixtureDef table_fixture;
  table_fixture.shape = &table_box;
  table->CreateFixture(&table_fixture);

  b2BodyDef object_def;
  object_def.type = b2_dynamicBody;
  b2Body* object = world.CreateBody(&object_def);
  b2CircleShape circle;
  circle.m_radius = 1;
  b2FixtureDef object_fixture;
  object_fixture.shape = &circle;
  object_fixture.density = 0.05f;
  object_fixture.friction = 0.01f;
  object->CreateFixture(&object_fixture);
  b2FrictionJointDef object_joint;
  object_joint.bodyA = table;
  object_joint.bodyB = object;
  object_joint.maxForce = 5;
  object_joint.maxTorque = 2;
  world.CreateJoint(&object_joint);

  // push3: init_angle = np.arctan(ry/rx) in double; push4: the given angle.
  double angle = mode == 3 ? std::atan(ry / rx) : theta;
  b2BodyDef hand_def;
  hand_def.type = b2_dynamicBody;
  hand_def.position.Set((float)rx, (float)ry);
  hand_def.angle = (float)angle;
  b2Body* hand = world.CreateBody(&hand_def);
  b2PolygonShape hand_box;
  hand_box.SetAsBox(0.3f, 1.0f);
  b2FixtureDef hand_fixture;
  hand_fixture.shape = &hand_box;
  hand_fixture.density = 0.1f;
  hand_fixture.friction = 0.1f;
  hand->CreateFixture(&hand_fixture);
  b2FrictionJointDef hand_joint;
  hand_joint.bodyA = table;
  hand_joint.bodyB = hand;
  hand_joint.maxForce = 2;
  hand_joint.maxTorque = 2;
  world.CreateJoint(&hand_joint);

  float vx, vy;
  if (mode == 3) {
    // b2Vec2 difference (float), NumPy norm (double) cast to float, float division and * 5.
    b2Vec2 d = object->GetPosition() - hand->GetPosition();
    float norm = (float)std::sqrt((double)d.x * d.x + (double)d.y * d.y);
    b2Vec2 unit(d.x / norm, d.y / norm);
    b2Vec2 scaled(unit.x * 5.0f, unit.y * 5.0f);
    vx = (float)((double)scaled.x + nx);
    vy = (float)((double)scaled.y + ny);
  } else {
    double xv = -rx, yv = -ry;
    double norm = std::sqrt(xv * xv + yv * yv);
    vx = (float)(xv / norm * 10 + nx);
    vy = (float)(yv / norm * 10 + ny);
  }

  int n = (int)(tr * 10);
  bool stopped = false;
  for (int t = 0; t < n + 100; ++t) {
    if (!stopped) {
      double torque = (double)hand->GetMass() * (0 - (double)hand->GetAngularVelocity()) * 30.0;
      hand->ApplyTorque((float)torque, true);
      b2Vec2 v = hand->GetLinearVelocity();
      float m = hand->GetMass();
      b2Vec2 error(vx - v.x, vy - v.y);
      b2Vec2 scaled(error.x * m, error.y * m);
      b2Vec2 force(scaled.x * 30.0f, scaled.y * 30.0f);
      hand->ApplyForce(force, hand->GetPosition(), true);
    }
    world.Step((float)(1.0 / 100), 10, 10);
    if (t == n - 1) stopped = true;
  }
  printf("%.9g %.9g %.9g %.9g %.9g %d\n", object->GetPosition().x, object->GetPosition().y,
         hand->GetPosition().x, hand->GetPosition().y, hand->GetAngle(), n);
}

int main() {
  int mode;
  double rx, ry, tr, theta, nx, ny;
  while (scanf("%d %lf %lf %lf %lf %lf %lf", &mode, &rx, &ry, &tr, &theta, &nx, &ny) == 7) {
    run(mode, rx, ry, tr, theta, nx, ny);
  }
  return 0;
}
