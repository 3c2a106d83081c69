# Every construct of the interface grammar, for the tests of the generated code.
# (Not part of the ROS package: only the crate's unit tests include these types.)

int32 NEG=-7
string GREETING="hello # not a comment"
float64 HALF=0.5
bool YES=true
wstring WIDE="wïde"
uint64 BIG=0xFFFFFFFFFFFFFFFF

bool flag true
byte b 7
char c 65
int8 i8 -8
uint64 u64 18446744073709551615
float32 f32 0.25
float64 f64 -1.5e3
string s "quoted \"text\""
string<=8 short_s 'abc'
wstring ws "wide"
wstring<=4 short_ws
int32[3] fixed_ints [1, 2, 3]
# More than 32 elements: beyond what serde derives for arrays.
float64[40] big_fixed
string[2] fixed_strings ['a', 'b']
uint8[4] fixed_bytes
uint8[] bytes [1, 2]
byte[<=4] bounded_bytes
int16[<=3] bounded_ints [5]
string<=3[<=2] bounded_strings
Inner inner
Inner[<=2] inners
Inner[2] inner_pair
geometry_msgs/Point point
# A Rust keyword as a field name.
int32 type 3
# A Rust identifier that cannot even be raw.
bool self false
