// Linear actuator of the stiffness validation rig: serial protocol version 1.
// Layer: rig firmware (Arduino Uno + TB6600 + 17HS3401 on a 4 mm-lead ball screw).
// Protocol: hardware/rig/SERIAL_PROTOCOL.md. Needs the AccelStepper library (Mike McCauley).
#include <AccelStepper.h>

// --- wiring (see SERIAL_PROTOCOL.md) ------------------------------------------------------
const uint8_t PIN_PUL = 9;
const uint8_t PIN_DIR = 8;
const uint8_t PIN_ENA = 7;
const uint8_t PIN_LIMIT_NEG = 2;  // active low, INPUT_PULLUP
const uint8_t PIN_LIMIT_POS = 3;
// ENA is the TB6600's *disable* input. true: pulling the pin LOW disables (frees) the motor;
// false: driving it HIGH disables it. Match your wiring before the first run.
const bool ENA_ACTIVE_LOW = true;

// --- axis constants ----------------------------------------------------------------------
const long STEPS_PER_M = 400000L;  // 200 steps/rev * 8 microsteps / 0.004 m lead
const long MAX_SPEED = 16000L;     // steps/s (40 mm/s)
const long ACCEL = 80000L;         // steps/s^2
const long MIN_STEPS = -16000L;    // -40 mm
const long MAX_STEPS = 16000L;     // +40 mm
const unsigned long WATCHDOG_MS = 1000UL;

AccelStepper stepper(AccelStepper::DRIVER, PIN_PUL, PIN_DIR);
char line[48];
uint8_t lineLen = 0;
uint8_t fault = 0;
bool enabled = false;
unsigned long lastLineMs = 0;

void setEnabled(bool on) {
  enabled = on;
  // Energised = ENA not asserted.
  digitalWrite(PIN_ENA, (on == ENA_ACTIVE_LOW) ? HIGH : LOW);
}

void reply(const char *text) { Serial.println(text); }

void replyPos() {
  Serial.print(F("POS "));
  Serial.print(stepper.currentPosition());
  Serial.print(' ');
  Serial.print(stepper.distanceToGo() != 0 ? 1 : 0);
  Serial.print(' ');
  Serial.println(fault);
}

bool parseLong(const char *s, long *out) {
  char *end;
  if (*s == '\0') return false;
  *out = strtol(s, &end, 10);
  return *end == '\0';
}

void execute(char *cmd) {
  char *arg = strchr(cmd, ' ');
  if (arg != NULL) *arg++ = '\0';
  long value = 0;
  if (strcmp(cmd, "PING") == 0 && arg == NULL) {
    reply("PONG linact 1");
  } else if (strcmp(cmd, "CFG?") == 0 && arg == NULL) {
    Serial.print(F("CFG ")); Serial.print(STEPS_PER_M); Serial.print(' ');
    Serial.print(MAX_SPEED); Serial.print(' '); Serial.print(ACCEL); Serial.print(' ');
    Serial.print(MIN_STEPS); Serial.print(' '); Serial.println(MAX_STEPS);
  } else if (strcmp(cmd, "POS?") == 0 && arg == NULL) {
    replyPos();
  } else if (strcmp(cmd, "STOP") == 0 && arg == NULL) {
    stepper.stop();
    reply("OK");
  } else if (strcmp(cmd, "ZERO") == 0 && arg == NULL) {
    if (stepper.distanceToGo() != 0) { reply("ERR MOVING"); return; }
    stepper.setCurrentPosition(0);
    fault = 0;
    reply("OK");
  } else if (arg != NULL && (strcmp(cmd, "EN") == 0 || strcmp(cmd, "SPEED") == 0 ||
                             strcmp(cmd, "MOVE") == 0)) {
    if (!parseLong(arg, &value)) { Serial.print(F("ERR ARG ")); Serial.println(arg); return; }
    if (strcmp(cmd, "EN") == 0) {
      if (value != 0 && value != 1) { Serial.print(F("ERR ARG ")); Serial.println(arg); return; }
      if (value == 0 && stepper.distanceToGo() != 0) {
        stepper.setCurrentPosition(stepper.currentPosition());  // stop at once
      }
      setEnabled(value == 1);
      reply("OK");
    } else if (strcmp(cmd, "SPEED") == 0) {
      if (value < 1 || value > MAX_SPEED) { Serial.print(F("ERR RANGE ")); Serial.println(value); return; }
      stepper.setMaxSpeed((float)value);
      reply("OK");
    } else {  // MOVE
      if (!enabled) { reply("ERR DISABLED"); return; }
      if (value < MIN_STEPS || value > MAX_STEPS) { Serial.print(F("ERR RANGE ")); Serial.println(value); return; }
      long here = stepper.currentPosition();
      if ((digitalRead(PIN_LIMIT_NEG) == LOW && value < here) ||
          (digitalRead(PIN_LIMIT_POS) == LOW && value > here)) {
        reply("ERR RANGE limit");
        return;
      }
      fault = 0;
      stepper.moveTo(value);
      reply("OK");
    }
  } else {
    Serial.print(F("ERR UNKNOWN ")); Serial.println(cmd);
  }
}

void setup() {
  pinMode(PIN_ENA, OUTPUT);
  pinMode(PIN_LIMIT_NEG, INPUT_PULLUP);
  pinMode(PIN_LIMIT_POS, INPUT_PULLUP);
  setEnabled(false);
  stepper.setMaxSpeed(4000.0);
  stepper.setAcceleration((float)ACCEL);
  Serial.begin(115200);
  reply("READY");
  lastLineMs = millis();
}

void loop() {
  // Limit switches: hard stop when moving towards a closed switch.
  long togo = stepper.distanceToGo();
  if ((togo < 0 && digitalRead(PIN_LIMIT_NEG) == LOW) ||
      (togo > 0 && digitalRead(PIN_LIMIT_POS) == LOW)) {
    stepper.setCurrentPosition(stepper.currentPosition());
    fault = 1;
  }
  // Watchdog: the host must talk to us while a move runs.
  if (togo != 0 && millis() - lastLineMs > WATCHDOG_MS && fault == 0) {
    stepper.stop();
    fault = 2;
  }
  if (enabled) stepper.run();

  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\r') continue;
    if (c == '\n') {
      line[lineLen] = '\0';
      lastLineMs = millis();
      if (lineLen > 0) execute(line);
      lineLen = 0;
    } else if (lineLen < sizeof(line) - 1) {
      line[lineLen++] = c;
    } else {
      lineLen = 0;  // overlong line: drop it
      reply("ERR ARG overlong");
    }
  }
}
